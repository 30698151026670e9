"""The atomic writers: all or nothing, 0644 files, no temporary left behind."""

from __future__ import annotations

import stat
from pathlib import Path

import pytest

from ahrsref.atomic import atomic_file, atomic_folder, staged_files, write_bytes, write_text


def _mode(p: Path) -> int:
    return stat.S_IMODE(p.stat().st_mode)


def test_file_written_whole_with_mode_0644(tmp_path: Path):
    p = write_text(tmp_path / "sub" / "a.txt", "hello\n")
    assert p.read_text() == "hello\n" and _mode(p) == 0o644
    write_bytes(p, b"again")
    assert p.read_bytes() == b"again"
    assert sorted(x.name for x in p.parent.iterdir()) == ["a.txt"]


def test_file_failure_keeps_the_old_content(tmp_path: Path):
    p = write_text(tmp_path / "a.txt", "old")
    with pytest.raises(RuntimeError, match="boom"), atomic_file(p) as tmp:
        tmp.write_text("half")
        raise RuntimeError("boom")
    assert p.read_text() == "old"
    assert [x.name for x in tmp_path.iterdir()] == ["a.txt"]


def test_folder_replaced_whole(tmp_path: Path):
    dest = tmp_path / "d"
    with atomic_folder(dest) as tmp:
        (tmp / "x").write_text("1")
    assert _mode(dest) == 0o755 and (dest / "x").read_text() == "1"
    with atomic_folder(dest) as tmp:
        (tmp / "y").write_text("2")
    assert sorted(f.name for f in dest.iterdir()) == ["y"]  # the old folder is gone, not merged
    assert [x.name for x in tmp_path.iterdir()] == ["d"]


def test_folder_failure_keeps_the_old_one(tmp_path: Path):
    dest = tmp_path / "d"
    dest.mkdir()
    (dest / "keep").write_text("k")
    with pytest.raises(KeyboardInterrupt), atomic_folder(dest) as tmp:
        (tmp / "new").write_text("n")
        raise KeyboardInterrupt
    assert sorted(f.name for f in dest.iterdir()) == ["keep"]
    assert [x.name for x in tmp_path.iterdir()] == ["d"]


def test_staged_files_merge_and_failure(tmp_path: Path):
    dest = tmp_path / "out"
    dest.mkdir()
    (dest / "other.txt").write_text("mine")
    (dest / "a.txt").write_text("old a")
    with staged_files(dest) as tmp:
        (tmp / "a.txt").write_text("new a")
        (tmp / "sub").mkdir()
        (tmp / "sub" / "b.txt").write_text("b")
    assert (dest / "a.txt").read_text() == "new a" and (dest / "sub" / "b.txt").read_text() == "b"
    assert (dest / "other.txt").read_text() == "mine" and _mode(dest / "a.txt") == 0o644
    with pytest.raises(ValueError), staged_files(dest) as tmp:
        (tmp / "a.txt").write_text("never")
        raise ValueError
    assert (dest / "a.txt").read_text() == "new a"
    assert [x.name for x in tmp_path.iterdir()] == ["out"]

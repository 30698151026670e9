"""The atomic writers: all or nothing, 0644 files, no temporary left behind."""

from __future__ import annotations

import os
import stat
import time
from pathlib import Path

import pytest

from ahrsref.atomic import atomic_file, atomic_folder, staged_files, visible, write_bytes, write_text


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


def _dead_pid() -> int:
    """The id of a process that has exited (and been reaped)."""
    import subprocess
    import sys

    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_the_next_write_removes_what_a_killed_writer_left(tmp_path: Path):
    """kill -9 leaves .NAME.PID.XXXX.tmp files and folders and .NAME.old-PID copies; the next write
    to the same place removes those of dead processes and keeps a live writer's."""
    from ahrsref.atomic import clean_stale

    dead = _dead_pid()
    dest = tmp_path / "smoothed.parquet"
    dest.write_text("current")
    (tmp_path / f".smoothed.parquet.{dead}.abc12345.tmp").write_text("half written")
    (tmp_path / f".smoothed.parquet.{dead}.def45678.tmp").mkdir()
    (tmp_path / f".smoothed.parquet.{dead}.def45678.tmp" / "x").write_text("x")
    live = tmp_path / f".smoothed.parquet.{os.getpid()}.zzzzzzzz.tmp"
    live.write_text("a write in progress")
    other = tmp_path / f".other.parquet.{dead}.abc12345.tmp"
    other.write_text("not ours")
    sibling = tmp_path / f".smoothed.parquet.2024.{dead}.abcd1234.tmp"  # a write of smoothed.parquet.2024
    sibling.write_text("another destination's")
    recent = tmp_path / f".smoothed.parquet.{dead}.recent12.tmp"
    recent.write_text("maybe a writer on another host")
    old = time.time() - 3600.0
    for p in tmp_path.iterdir():
        if p != recent:
            os.utime(p, (old, old))
    write_text(dest, "new")
    assert dest.read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([dest.name, live.name, other.name, sibling.name,
                                                                 recent.name])
    assert clean_stale(dest) == []


def test_a_swap_killed_halfway_gets_the_old_folder_back(tmp_path: Path):
    """Killed between moving the old folder aside and the new one in: no folder, a .NAME.old-PID.
    The next write to it restores the old one first, then replaces it as asked."""
    dead = _dead_pid()
    dest = tmp_path / "RUN"
    old = tmp_path / f".RUN.old-{dead}"
    old.mkdir()
    (old / "meta.json").write_text("old")
    half = tmp_path / f".RUN.{dead}.q1w2e3r4.tmp"  # the new one, half built
    half.mkdir()
    os.utime(half, (time.time() - 3600.0,) * 2)
    from ahrsref.atomic import clean_stale

    clean_stale(dest)
    assert (dest / "meta.json").read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["RUN"]
    with atomic_folder(dest) as tmp:
        (tmp / "meta.json").write_text("new")
    assert (dest / "meta.json").read_text() == "new" and sorted(p.name for p in tmp_path.iterdir()) == ["RUN"]


def test_replacing_a_folder_is_one_step_where_the_system_swaps(tmp_path: Path, monkeypatch):
    """On Linux the new folder and the old one exchange places (renameat2): no rename aside, so no
    moment without the folder. Elsewhere the two renames remain."""
    import sys

    from ahrsref import atomic

    dest = tmp_path / "RUN"
    dest.mkdir()
    (dest / "meta.json").write_text("old")
    calls = []
    real = Path.rename
    def spy(self: Path, target: Path) -> Path:
        calls.append((self.name, str(target)))
        return real(self, target)

    monkeypatch.setattr(Path, "rename", spy)
    with atomic_folder(dest) as tmp:
        (tmp / "meta.json").write_text("new")
    assert (dest / "meta.json").read_text() == "new" and sorted(p.name for p in tmp_path.iterdir()) == ["RUN"]
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir()
    b.mkdir()
    (a / "x").write_text("a")
    if sys.platform.startswith("linux") and atomic.exchange(a, b):  # the call exists here
        assert (b / "x").read_text() == "a" and not (a / "x").exists()
        assert calls == [], calls  # the folder was swapped in, not renamed aside and back


def test_messages_name_the_output_not_its_temporary(tmp_path: Path):
    """`visible` maps the temporaries this process made to their outputs' names, nothing else:
    a user's own folder that looks like one keeps its name."""
    own = tmp_path / ".cache.123.abcdefgh.tmp" / "run" / "mag.parquet"
    assert visible(own) == str(own)
    with atomic_folder(tmp_path / "S") as folder, atomic_file(folder / "summary.csv") as tmp:
        assert visible(tmp) == str(tmp_path / "S" / "summary.csv")
        assert visible(folder / "r1" / "report.md") == str(tmp_path / "S" / "r1" / "report.md")

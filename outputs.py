"""The one guard every command puts its output paths through (layer 0, standard library).

`check_out` refuses, before any work is done, an output path that cannot be
written or would damage what is not the command's own:

* a path that names no file or folder of its own (``.``, ``..``, ``/``, empty);
* a file on its way (``--out afile/sub``), a folder where a file is expected and
  the reverse;
* a place inside a run folder (any folder holding ``meta.json`` at or above
  it, and every run the command reads), except where the command names the one
  run it may write into (``inside_run``), and even there never one of the run's
  own tables (`RUN_ENTRIES`);
* a folder whose nearest existing ancestor this process may not write in.

Messages are one line: ``--out PATH: what is wrong (what is expected)``.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path
from typing import Literal

from ahrsref.errors import InputError

#: What a run folder holds (DESIGN.md): no command writes over these but the run's own writer.
RUN_ENTRIES = ("meta.json", "imu.parquet", "mag.parquet", "scored.parquet", "attitude", "aiding")

__all__ = ["RUN_ENTRIES", "check_out", "is_run_folder", "run_folder_at_or_above"]


def is_run_folder(path: Path) -> bool:
    """``path`` holds a run: meta.json and imu.parquet (DESIGN.md's run folder), not just any
    project's meta.json."""
    return (path / "meta.json").is_file() and (path / "imu.parquet").exists()


def run_folder_at_or_above(path: Path) -> Path | None:
    """The nearest run folder (`is_run_folder`) at or above ``path`` (resolved), or None."""
    p = path.resolve()
    for a in (p, *p.parents):
        if is_run_folder(a):
            return a
    return None


def _writable_base(path: Path) -> Path:
    """The nearest existing folder at or above ``path``."""
    for a in (path, *path.parents):
        if a.exists():
            return a
    return Path("/")


def _unsafe_character(text: str) -> str | None:
    """The first character of ``text`` that breaks a one-line message or a listing: a control
    character, a line or paragraph separator (letters of any script, NBSP and joiners are fine)."""
    import unicodedata

    return next((c for c in text if unicodedata.category(c) in ("Cc", "Zl", "Zp")), None)


def _plain_path(out: str | os.PathLike[str], kind: str, flag: str) -> tuple[Path, Path, str]:
    """(path, resolved, message head) of ``out`` once its text and the folders on its way are
    sound: no control characters, a name of its own, no link, no file on the way, the right kind."""
    text = os.fspath(out)
    bad = _unsafe_character(text)
    if bad is not None or text != text.strip():
        what = f"the character {bad!r}" if bad is not None else "surrounding blanks"
        raise InputError(f"{flag} {text!r}: the path has {what} (expected a plain path)")
    path = Path(out)
    head = f"{flag} {text}"
    try:
        resolved = path.resolve()
    except (RuntimeError, OSError) as exc:  # a symlink loop
        raise InputError(f"{head}: cannot be resolved ({exc})") from None
    if not text or path.name in ("", ".", "..") or resolved == Path(resolved.anchor):
        raise InputError(f"{head}: names no {kind} of its own (expected a path such as ./NAME)")
    if path.is_symlink():
        raise InputError(f"{head}: is a symbolic link (expected the {kind} itself: its writer replaces it "
                         "beside the link)")
    for a in resolved.parents:
        if a.exists() and not a.is_dir():
            raise InputError(f"{head}: {a} is a file, expected a folder")
    if kind == "file" and path.is_dir():
        raise InputError(f"{head}: is a folder, expected a file")
    if kind == "folder" and path.exists() and not path.is_dir():
        raise InputError(f"{head}: is a file, expected a folder")
    return path, resolved, head


def _outside_runs(resolved: Path, head: str, kind: str, runs: Iterable[str | os.PathLike[str]],
                  inside_run: str | os.PathLike[str] | None, any_run: bool, run_folder_ok: bool) -> None:
    """Refuse ``resolved`` inside a run folder (see `check_out`'s arguments)."""
    own = Path(inside_run).resolve() if inside_run is not None else None
    holders = {Path(r).resolve() for r in runs}
    read = set(holders)
    above = run_folder_at_or_above(resolved)
    if above is not None:
        holders.add(above)
    entries = {e.lower() for e in RUN_ENTRIES}  # case too: on a case-insensitive disk Meta.json is meta.json
    for r in sorted(holders):
        if resolved == r:
            if kind == "folder" and run_folder_ok and r not in read:
                continue  # the writer replaces a whole run folder, all or nothing
            raise InputError(f"{head}: is the run folder {r} (expected a {kind} of its own outside it)")
        if r not in resolved.parents:
            continue
        if r == own or any_run:
            first = resolved.relative_to(r).parts[0]
            if first.lower() in entries:
                raise InputError(f"{head}: would overwrite a table of the run ({first}; expected another name)")
            continue
        raise InputError(f"{head}: inside the run folder {r} (expected a {kind} outside it)")


def check_out(out: str | os.PathLike[str], kind: Literal["file", "folder"], *, flag: str = "--out",
              runs: Iterable[str | os.PathLike[str]] = (), inside_run: str | os.PathLike[str] | None = None,
              any_run: bool = False, run_folder_ok: bool = False, suffix: str | None = None) -> Path:
    """``out`` as a Path once it is safe to write there as a ``kind`` (InputError otherwise).

    ``runs``: the run folders the command reads (never written into, unless ``inside_run``);
    ``inside_run``: the one run folder the output may sit in (not over one of its tables);
    ``any_run``: any run folder may hold it, never over its tables (a calibration for another run);
    ``run_folder_ok``: a folder output may replace an existing run folder (simulate, import);
    ``suffix``: the file name's required ending (e.g. ``.json``).
    """
    path, resolved, head = _plain_path(out, kind, flag)
    _outside_runs(resolved, head, kind, runs, inside_run, any_run, run_folder_ok)
    if suffix is not None and path.suffix.lower() != suffix:
        raise InputError(f"{head}: expected a file name ending in {suffix}")
    base = _writable_base(resolved.parent)  # every writer builds its output beside the destination
    if not os.access(base, os.W_OK | os.X_OK):
        raise InputError(f"{head}: cannot write in {base} (permission denied)")
    return path

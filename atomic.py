"""All-or-nothing writes: one file, one folder, or a set of files merged into a folder.

Every writer builds its output beside the destination (a hidden temporary
name in the same folder, so the final move is a rename on one file system)
and moves it in only when the build finished; on any exception (Ctrl-C
included) the temporary is removed and the destination is as it was.

* `atomic_file(path)`: a context manager yielding a temporary path; on success
  ``os.replace(tmp, path)``. The file ends with mode ``0o644`` (the mode of
  every table of a run), not ``tempfile.mkstemp``'s ``0o600``.
  `write_bytes` / `write_text` are the one-call forms.
* `atomic_folder(path)`: yields an empty temporary sibling folder; on success
  it and the old folder (if any) swap places in one step (`exchange`, Linux's
  renameat2) and the old one is removed. Where that call does not exist the
  old folder is renamed aside and the new one into place (a failure of the
  second rename puts the old one back).
  The folder ends with mode ``0o755``.
* `staged_files(path)`: yields an empty temporary sibling folder; on success
  each file in it is moved into ``path`` (created if needed), replacing a file
  of the same name and leaving other files of ``path`` alone. Each file is
  replaced atomically; the set is complete or, on a failure while building,
  not started.

Every temporary name carries the writer's process id (``.NAME.PID.XXXX.tmp``,
``.NAME.old-PID``); a writer killed with -9 leaves them behind, and the next
write to the same place removes those whose process is gone (`clean_stale`).

Standard library only (layer 0).
"""

from __future__ import annotations

import os
import re
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

FILE_MODE = 0o644
FOLDER_MODE = 0o755

__all__ = ["FILE_MODE", "FOLDER_MODE", "atomic_file", "atomic_folder", "clean_stale", "staged_files", "visible",
           "write_bytes", "write_text"]


#: A dead writer's temporaries are removed only when at least this old [s]: a writer on another
#: host of a shared file system has a process id this machine does not know.
STALE_AGE_S = 600.0


def _alive(pid: int) -> bool:
    if pid == os.getpid() or pid > 2**22:  # no such pid here (Linux's pid_max is at most 2**22)
        return pid == os.getpid()
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, ValueError):  # another user's live process, or no pid at all
        return True
    return True


def clean_stale(dest: Path) -> list[Path]:
    """Remove the temporaries a killed writer of ``dest`` left beside it (their process is gone);
    returns what was removed. A writer killed between moving the old ``dest`` aside and the new one
    in left no ``dest``: its ``.NAME.old-PID`` (a real folder) is the last complete one and is put
    back instead. Only the names this module makes match (``.NAME.PID.XXXXXXXX.tmp``, ``.NAME.old-PID``),
    only those older than `STALE_AGE_S` are removed, and nothing here ever fails the write."""
    import time

    pattern = re.compile(rf"\.{re.escape(dest.name)}\.(?:(\d{{1,10}})\.[a-z0-9_]{{8}}\.tmp|old-(\d{{1,10}}))")
    removed: list[Path] = []
    try:
        entries = list(dest.parent.iterdir())
    except OSError:
        return removed
    now = time.time()
    for p in entries:
        m = pattern.fullmatch(p.name)
        if m is None or _alive(int(m.group(1) or m.group(2))):
            continue
        try:
            if m.group(2) and p.is_dir() and not p.is_symlink() and not dest.exists() and not dest.is_symlink():
                p.rename(dest)
                continue
            if now - p.lstat().st_mtime < STALE_AGE_S:
                continue
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            else:
                p.unlink()
            removed.append(p)
        except OSError:  # a racing cleaner, another user's file: best effort
            continue
    return removed


#: The temporaries this process made (name -> the output's name), for `visible`.
_MADE: dict[str, str] = {}


def visible(path: str | bytes | os.PathLike[str]) -> str:
    """``path`` with each temporary this process made (``.NAME.PID.XXXXXXXX.tmp``) named as the
    output it becomes (``NAME``): what a message about a refused write should name. A user's own
    file of such a name is left as it is."""
    parts = Path(os.fsdecode(path) if isinstance(path, bytes) else str(path)).parts
    return str(Path(*[_MADE.get(p, p) for p in parts])) if parts else str(path)


def _prefix(dest: Path) -> str:
    return f".{dest.name}.{os.getpid()}."


@contextmanager
def atomic_file(path: str | os.PathLike[str], mode: int = FILE_MODE) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; moved onto ``path`` when the block succeeds."""
    dest = Path(path)
    dest.parent.mkdir(parents=True, exist_ok=True)
    clean_stale(dest)
    fd, name = _named_after(dest, tempfile.mkstemp)
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        os.chmod(tmp, mode)
        os.replace(tmp, dest)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_bytes(path: str | os.PathLike[str], data: bytes, mode: int = FILE_MODE) -> Path:
    """Write ``data`` to ``path`` atomically; returns the path."""
    with atomic_file(path, mode) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def write_text(path: str | os.PathLike[str], text: str, encoding: str = "utf-8", mode: int = FILE_MODE) -> Path:
    """Write ``text`` to ``path`` atomically; returns the path."""
    return write_bytes(path, text.encode(encoding), mode)


def _temp_sibling(dest: Path) -> Path:
    dest.parent.mkdir(parents=True, exist_ok=True)
    clean_stale(dest)
    tmp = Path(_named_after(dest, tempfile.mkdtemp))
    tmp.chmod(FOLDER_MODE)
    return tmp


def _named_after(dest: Path, make: Any) -> Any:
    """``make(prefix, suffix, dir)`` for a temporary beside ``dest``; a refusal (permission, a
    full disk) names ``dest``, the output the user asked for, not the hidden temporary."""
    try:
        made = make(prefix=_prefix(dest), suffix=".tmp", dir=dest.parent)
    except OSError as exc:
        raise OSError(exc.errno, exc.strerror, str(dest)) from None
    _MADE[Path(made if isinstance(made, str) else made[1]).name] = dest.name
    return made


def exchange(a: Path, b: Path) -> bool:
    """Swap the paths ``a`` and ``b`` in one step (Linux ``renameat2(RENAME_EXCHANGE)``); False
    where the system has no such call (the caller then renames twice)."""
    import ctypes
    import errno

    try:
        fn = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd, rename_exchange = -100, 2
    if fn(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.EOPNOTSUPP):  # old kernel, or a file system without it
        return False
    raise OSError(err, os.strerror(err), str(b))


def _swap_in(tmp: Path, dest: Path) -> None:
    if not dest.exists():
        tmp.rename(dest)
        return
    if exchange(tmp, dest):  # no moment without a dest: the old one is now at tmp
        shutil.rmtree(tmp, ignore_errors=True)
        return
    old = dest.with_name(f".{dest.name}.old-{os.getpid()}")
    if old.exists():
        shutil.rmtree(old)
    dest.rename(old)
    try:
        tmp.rename(dest)
    except BaseException:
        old.rename(dest)
        raise
    shutil.rmtree(old, ignore_errors=True)


@contextmanager
def atomic_folder(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield an empty temporary folder beside ``path``; it replaces ``path`` when the block succeeds.

    The caller decides beforehand whether an existing ``path`` may be replaced.
    """
    dest = Path(path)
    tmp = _temp_sibling(dest)
    try:
        yield tmp
        _swap_in(tmp, dest)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


@contextmanager
def staged_files(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield an empty temporary folder beside ``path``; its files are moved into ``path`` on success."""
    dest = Path(path)
    tmp = _temp_sibling(dest)
    try:
        yield tmp
        dest.mkdir(parents=True, exist_ok=True)
        for f in sorted(tmp.rglob("*")):
            if f.is_file():
                target = dest / f.relative_to(tmp)
                target.parent.mkdir(parents=True, exist_ok=True)
                os.chmod(f, FILE_MODE)
                os.replace(f, target)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)

"""Safe output paths: every file the CLI writes goes through here.

* :func:`atomic_output` / :func:`atomic_write` write into a temporary file in the target's
  folder and rename it over the target, so a reader never sees half a file and a failed
  write leaves the old one.  Only a regular file or a missing path is replaced: a device
  node (``/dev/full``), a folder, a symbolic link, a FIFO or a socket is refused
  (:class:`OutputError`), and so is a path under a file.
* :func:`guard` turns an ``OSError`` of a block that writes under a path (an unwritable
  folder, a full disk) into an :class:`OutputError` naming that path and the option that
  gave it, which the CLI prints as one line.
* :func:`check_writable` creates (and removes) a file where an output will go, so that a
  command refuses an unwritable path before its work, not after it.
* :func:`all_or_nothing` removes the files a failed block added to a folder: a command
  writing several files leaves all of them or none of the new ones.
"""
from __future__ import annotations

import contextlib
import os
import shutil
import stat
import tempfile
import uuid
from pathlib import Path
from typing import Iterator

from rbench.errors import RbenchError

_KINDS = ((stat.S_ISDIR, "a folder"), (stat.S_ISLNK, "a symbolic link"),
          (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
          (stat.S_ISFIFO, "a FIFO"), (stat.S_ISSOCK, "a socket"))


class OutputError(RbenchError):
    """An output path rbench refuses or cannot write: ``FLAG PATH: REASON``."""

    def __init__(self, path, reason: str, flag: str = ""):
        self.path, self.reason, self.flag = str(path), reason, flag
        super().__init__(str(self))

    def __str__(self) -> str:
        return f"{self.flag + ' ' if self.flag else ''}{self.path}: {self.reason}"

    def __reduce__(self):  # picklable (sweep children, Dask)
        return (type(self), (self.path, self.reason, self.flag))


def reason(exc: Exception, *known) -> str:
    """The system's words for ``exc`` (``Permission denied``, ``No space left on device``;
    SQLite's ``database or disk is full``) and the file it concerns, when it names one
    other than the ``known`` paths (the target and its temporary file: the message names
    the target already)."""
    text = getattr(exc, "strerror", None) or str(exc)
    where = getattr(exc, "filename", None)
    if where is None or str(where) in {str(k) for k in known}:
        return text
    return f"{text} ({where})"


def _kind(mode: int) -> str | None:
    return next((name for test, name in _KINDS if test(mode)), None)


def check_parents(path, flag: str = "") -> Path:
    """``path`` after checking that its nearest existing ancestor is a folder (an
    :class:`OutputError` naming that ancestor otherwise: nothing can be created under a
    file)."""
    path = Path(path)
    for parent in path.parents:
        if os.path.lexists(parent):
            if not parent.is_dir():
                raise OutputError(path, f"{parent} is not a folder", flag)
            break
    return path


def check_target(path, flag: str = "") -> Path:
    """``path`` if it is a regular file (not a link to one) or missing, with a folder
    above it; else an :class:`OutputError` saying what it is."""
    path = check_parents(path, flag)
    try:
        mode = os.lstat(path).st_mode
    except FileNotFoundError:
        return path
    except OSError as exc:
        raise OutputError(path, f"cannot check it: {reason(exc)}", flag) from None
    kind = _kind(mode)
    if kind is not None:
        raise OutputError(path, f"is {kind}: refusing to replace it (give a file path)", flag)
    return path


def check_folder(path, flag: str = "") -> Path:
    """``path`` if it is a folder (or a link to one) or missing, with a folder above it."""
    path = check_parents(path, flag)
    if os.path.lexists(path) and not path.is_dir():
        raise OutputError(path, "is not a folder (give a folder path)", flag)
    return path


def check_writable(path, flag: str = "") -> Path:
    """``path`` after creating a file in the folder it will be written to (``path`` itself
    if it is a folder, else its nearest existing ancestor; the file is removed at once):
    an :class:`OutputError` naming ``path`` and ``flag`` if that fails (a read-only folder,
    ``/proc``), before the command spends any time.  Permission bits are not consulted:
    root ignores them, and only a real attempt tells."""
    path = Path(path)
    folder = next((p for p in (path, *path.parents) if p.is_dir()), Path("."))
    try:
        fd, probe = tempfile.mkstemp(prefix=".rbench-probe-", dir=folder)
    except OSError as exc:
        raise OutputError(path, f"cannot write: {exc.strerror or exc} (creating a file "
                          f"in {folder})", flag) from None
    os.close(fd)
    os.unlink(probe)
    return path


@contextlib.contextmanager
def all_or_nothing(folder) -> Iterator[Path]:
    """Yield ``folder``; if the block raises (a full disk after its first files, Ctrl-C),
    remove what it added to ``folder`` -- new entries, and the folder and its parents if
    the block created them -- so a failed command leaves no partial set of files.  Files
    that existed before are not touched here (each is replaced atomically or not at
    all)."""
    folder = Path(folder)
    made = [p for p in (folder, *folder.parents) if not os.path.lexists(p)]
    before = set(os.listdir(folder)) if folder.is_dir() else set()
    try:
        yield folder
    except BaseException:
        _remove_added(folder, before, made)
        raise


def _remove_added(folder: Path, before: set[str], made: list[Path]) -> None:
    names = set(os.listdir(folder)) if folder.is_dir() else set()
    for name in names - before:
        p = folder / name
        with contextlib.suppress(OSError):
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            else:
                p.unlink()
    for p in made:                                   # deepest first
        with contextlib.suppress(OSError):
            p.rmdir()


@contextlib.contextmanager
def guard(path, flag: str = "") -> Iterator[None]:
    """Inside the block, an ``OSError`` becomes an :class:`OutputError` on ``path`` and an
    :class:`OutputError` without an option gets ``flag``."""
    try:
        yield
    except OutputError as exc:
        if exc.flag or not flag:
            raise
        raise OutputError(exc.path, exc.reason, flag) from None
    except OSError as exc:
        raise OutputError(path, f"cannot write: {reason(exc, path)}", flag) from None


@contextlib.contextmanager
def atomic_output(path, flag: str = "") -> Iterator[Path]:
    """Yield a temporary path next to ``path`` (same folder, same name ending, so writers
    that go by the extension still do); when the block ends, fsync it, give it the old
    file's permissions and rename it over ``path``.  The folder is created.  On any
    error the temporary file is removed and ``path`` is left as it was."""
    path = check_target(path, flag)
    tmp = path.with_name(f".{uuid.uuid4().hex[:12]}.{path.name}")
    with guard(path, flag):
        path.parent.mkdir(parents=True, exist_ok=True)
    try:
        yield tmp
        with open(tmp, "rb") as fh:       # on disk before it replaces the old file
            os.fsync(fh.fileno())
        with contextlib.suppress(FileNotFoundError):
            os.chmod(tmp, stat.S_IMODE(os.stat(check_target(path, flag)).st_mode))
        os.replace(tmp, path)
    except OSError as exc:
        raise OutputError(path, f"cannot write: {reason(exc, path, tmp)}", flag) from None
    finally:
        with contextlib.suppress(OSError):
            tmp.unlink()


def atomic_write(path, data: str | bytes, flag: str = "") -> Path:
    """Write ``data`` (text as UTF-8) to ``path`` through :func:`atomic_output`."""
    with atomic_output(path, flag) as tmp:
        tmp.write_bytes(data.encode("utf-8") if isinstance(data, str) else data)
    return Path(path)

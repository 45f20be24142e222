"""Error hierarchy of rbench.

Every error a user can cause (a bad file, an unknown dataset, a bad option) is an
:class:`RbenchError`; the CLI prints it as one line and exits 1.  Anything else is a
bug and keeps its traceback.
"""
from __future__ import annotations

import sys


class RbenchError(Exception):
    """Root of all errors rbench raises on purpose."""


class FormatError(RbenchError):
    """A dataset file is malformed.  Printed as ``path:line: message``.

    Parameters
    ----------
    path : str
        File name (or ``"<string>"`` for in-memory input).
    line : int or None
        1-based line number, or None when the problem concerns the whole file.
    message : str
        What is wrong, in the user's terms.
    """

    def __init__(self, path: str, line: int | None, message: str):
        self.path = str(path)
        self.line = line
        self.message = message
        super().__init__(str(self))

    def __str__(self) -> str:
        where = f"{self.path}:{self.line}" if self.line is not None else self.path
        return f"{where}: {self.message}"

    def __reduce__(self):  # keep picklable (multiprocessing, Dask)
        return (type(self), (self.path, self.line, self.message))


class DatasetError(RbenchError):
    """A dataset cannot be found, fetched, verified or used (not a parse error)."""


class ConfigError(RbenchError):
    """A specification (CLI option, TOML config) is invalid."""


def check_keys(cls, d, what: str) -> dict:
    """A copy of mapping ``d`` after checking that every key names a field of dataclass
    ``cls`` (ConfigError naming ``what`` and the unknown keys otherwise)."""
    import dataclasses

    d = dict(d)
    unknown = sorted(set(d) - {f.name for f in dataclasses.fields(cls)})
    if unknown:
        raise ConfigError(f"{what}: unknown key(s) {', '.join(map(repr, unknown))}")
    return d


_SAID: set[tuple[str, str, str]] = set()


def deprecated(old: str, new: str, where: str = "") -> None:
    """Tell the user, on stderr and once per process, that the spelling ``old`` still
    works for one release but ``new`` is the name now: ``rbench: warning: WHERE: OLD is
    deprecated, use NEW`` (``where``: the file or command that used it).  One line: a
    deprecation is not an error and must not bury the output."""
    if (old, new, where) in _SAID:
        return
    _SAID.add((old, new, where))
    print(f"rbench: warning: {where + ': ' if where else ''}{old} is deprecated, use {new}",
          file=sys.stderr)

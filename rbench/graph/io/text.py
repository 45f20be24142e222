"""Reading pose-graph text files into tagged token rows, with errors that name the line.

Shared by the g2o/TORO reader and the ground-truth table reader.  Numbers are converted a
whole tag at a time with NumPy; only when that fails is the offending line searched for,
so big files parse fast and errors still point at ``path:line``.
"""
from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np

from rbench.errors import FormatError

OUTLIER_MARKER = "# rbench:outlier"
"""A comment line that flags the next edge line as a ground-truth outlier (written by
rbench's writers; other readers treat it as a comment)."""


@dataclasses.dataclass
class TagRows:
    """All lines of one tag: their 1-based line numbers and their fields after the tag."""

    tag: str
    lines: list[int] = dataclasses.field(default_factory=list)
    fields: list[list[str]] = dataclasses.field(default_factory=list)
    flagged: list[bool] = dataclasses.field(default_factory=list)


def read_text(source: str | os.PathLike) -> tuple[str, str]:
    """Return ``(name, text)`` of a file, refusing binary and non-UTF-8 content."""
    path = Path(source)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise FormatError(str(path), None, "no such file") from None
    except IsADirectoryError:
        raise FormatError(str(path), None, "is a directory, not a pose-graph file") from None
    except OSError as exc:
        raise FormatError(str(path), None, f"cannot be read: {exc.strerror}") from None
    return str(path), decode(str(path), data)


def decode(name: str, data: bytes) -> str:
    if data.startswith(b"\xef\xbb\xbf"):  # UTF-8 byte-order mark (Windows editors)
        data = data[3:]
    if b"\x00" in data:
        raise FormatError(name, None, "binary content (NUL bytes): not a pose-graph text file")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = len(split_lines(data[: exc.start].decode("utf-8")))
        raise FormatError(name, line, "not UTF-8 text: not a pose-graph text file") from None


def split_lines(text: str) -> list[str]:
    """Lines as editors and Python's universal newlines count them: ended by ``\\n``,
    ``\\r\\n`` or ``\\r`` only (``str.splitlines`` also breaks at form feeds, ``\\x1c``-``\\x1e``,
    ``\\x85``, U+2028/U+2029, which shifts line numbers and splits comments)."""
    return text.replace("\r\n", "\n").replace("\r", "\n").split("\n")


def tokenize(name: str, text: str) -> tuple[dict[str, TagRows], list[tuple[int, str]]]:
    """Split text into rows per tag.  Blank lines and ``#`` comments are skipped; the
    :data:`OUTLIER_MARKER` comment flags the next tagged line.  Returns the rows per tag (in
    file order) and the list of ``(line, tag)`` in file order."""
    rows: dict[str, TagRows] = {}
    order: list[tuple[int, str]] = []
    flag = False
    for lineno, raw in enumerate(split_lines(text), start=1):
        s = raw.strip()
        if not s:
            continue
        if s[0] == "#":
            if s == OUTLIER_MARKER:
                flag = True
            continue
        parts = s.split()
        tag = parts[0]
        r = rows.get(tag)
        if r is None:
            r = rows[tag] = TagRows(tag)
        r.lines.append(lineno)
        r.fields.append(parts[1:])
        r.flagged.append(flag)
        order.append((lineno, tag))
        flag = False
    return rows, order


def check_field_counts(name: str, rows: TagRows, allowed: tuple[int, ...], what: str) -> int:
    """All rows of a tag must have the same, allowed number of fields; return it."""
    counts = np.fromiter((len(f) for f in rows.fields), dtype=np.int64, count=len(rows.fields))
    bad = np.flatnonzero(~np.isin(counts, allowed))
    if bad.size:
        k = int(bad[0])
        want = " or ".join(str(a) for a in allowed)
        raise FormatError(name, rows.lines[k],
                          f"{rows.tag} needs {want} fields after the tag ({what}), "
                          f"found {counts[k]}")
    first = counts[0]
    diff = np.flatnonzero(counts != first)
    if diff.size:
        k = int(diff[0])
        raise FormatError(name, rows.lines[k],
                          f"{rows.tag} has {counts[k]} fields here but {first} on line "
                          f"{rows.lines[0]}; a file must use one layout per tag")
    return int(first)


def to_ints(name: str, rows: TagRows, cols: slice, what: str) -> np.ndarray:
    """Integer columns (vertex ids) of every row; the first non-integer names its line."""
    cells = [f[cols] for f in rows.fields]
    try:
        return np.array(cells, dtype=np.int64).reshape(len(cells), -1)
    except (ValueError, OverflowError):
        pass
    for k, c in enumerate(cells):
        for tok in c:
            try:
                v = int(tok)
            except ValueError:
                raise FormatError(name, rows.lines[k],
                                  f"{rows.tag}: {what} {tok!r} is not an integer") from None
            if not -(2**63) <= v < 2**63:
                raise FormatError(name, rows.lines[k], f"{rows.tag}: {what} {tok} is too large")
    raise AssertionError("unreachable")  # pragma: no cover


def to_floats(name: str, rows: TagRows, cols: slice, what: str) -> np.ndarray:
    """Float columns of every row; non-numbers and NaN/inf are errors naming the line."""
    cells = [f[cols] for f in rows.fields]
    try:
        arr = np.array(cells, dtype=np.float64).reshape(len(cells), -1)
    except ValueError:
        for k, c in enumerate(cells):
            for tok in c:
                try:
                    float(tok)
                except ValueError:
                    raise FormatError(name, rows.lines[k],
                                      f"{rows.tag}: {what}: {tok!r} is not a number") from None
        raise AssertionError("unreachable")  # pragma: no cover
    bad = np.flatnonzero(~np.all(np.isfinite(arr), axis=1))
    if bad.size:
        k = int(bad[0])
        raise FormatError(name, rows.lines[k], f"{rows.tag}: {what} holds NaN or infinity")
    return arr


def first_duplicate(ids: np.ndarray) -> tuple[int, int] | None:
    """Positions ``(a, b)``, ``a < b``, of two equal entries of ``ids`` (the first such pair
    in sorted order), or None when all differ."""
    order = np.argsort(ids, kind="stable")
    dup = np.flatnonzero(ids[order][1:] == ids[order][:-1])
    if not dup.size:
        return None
    a, b = sorted((int(order[dup[0]]), int(order[dup[0] + 1])))
    return a, b


def upper_to_matrix(vals: np.ndarray, d: int) -> np.ndarray:
    """Symmetric ``(m, d, d)`` matrices from row-major upper triangles ``(m, d(d+1)/2)``."""
    iu = np.triu_indices(d)
    out = np.zeros((vals.shape[0], d, d))
    out[:, iu[0], iu[1]] = vals
    out[:, iu[1], iu[0]] = vals
    return out


def matrix_to_upper(mat: np.ndarray) -> np.ndarray:
    d = mat.shape[-1]
    iu = np.triu_indices(d)
    return mat[..., iu[0], iu[1]]

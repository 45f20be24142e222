"""Writers for g2o and TORO files such that ``load(write(g)) == g`` (g2o: bit-exact).

Numbers are written with Python's shortest round-trip representation (``repr``), so every
float64 reads back to the same bits.  Ground-truth outlier labels are kept as a comment line
:data:`~rbench.graph.io.text.OUTLIER_MARKER` before each outlier edge; other readers (g2o, GTSAM)
see an ordinary comment.

TORO output converts 3D quaternions to Euler angles, so a TORO round trip of a 3D graph is
exact only to about 1e-15 (rotation), not bit-exact; 2D TORO is bit-exact.
"""
from __future__ import annotations

import io
import os
from pathlib import Path

import numpy as np

from rbench import __version__
from rbench.numerics import lie
from rbench.errors import ConfigError
from rbench.graph.model import EdgeKind, PoseGraph
from rbench.graph.io import parametrization as P
from rbench.graph.io.text import OUTLIER_MARKER, matrix_to_upper

FORMATS = ("g2o", "toro")


def format_for_path(path: str | os.PathLike, fmt: str | None = None) -> str:
    """Output format: ``fmt`` if given, else by extension (``.g2o`` -> g2o, ``.graph`` ->
    toro)."""
    if fmt is not None:
        if fmt not in FORMATS:
            raise ConfigError(f"unknown output format {fmt!r}; use one of {', '.join(FORMATS)}")
        return fmt
    ext = Path(path).suffix.lower()
    if ext == ".g2o":
        return "g2o"
    if ext == ".graph":
        return "toro"
    raise ConfigError(f"cannot tell the output format of {str(path)!r} from its extension; "
                      "use .g2o or .graph, or give the format (--format g2o|toro)")


def write(graph: PoseGraph, path: str | os.PathLike, fmt: str | None = None) -> None:
    """Write ``graph`` to ``path`` in ``fmt`` (default: by extension)."""
    fmt = format_for_path(path, fmt)
    with open(path, "w", encoding="utf-8", newline="\n") as fh:
        _write(graph, fh, fmt)


def dumps(graph: PoseGraph, fmt: str = "g2o") -> str:
    """The text :func:`write` would produce."""
    format_for_path("x", fmt)
    buf = io.StringIO()
    _write(graph, buf, fmt)
    return buf.getvalue()


def _rows(*cols: np.ndarray) -> list[str]:
    """Rows of numbers joined by spaces; ints as ints, floats in shortest repr."""
    parts = []
    for c in cols:
        c = np.asarray(c)
        c = c.reshape(c.shape[0], int(np.prod(c.shape[1:], dtype=np.int64)))
        parts.append(c.tolist())
    out = []
    for row in zip(*parts):
        out.append(" ".join(repr(v) if isinstance(v, float) else str(v)
                            for block in row for v in block))
    return out


def _write(g: PoseGraph, fh, fmt: str) -> None:
    if np.any(g.kind == EdgeKind.PRIOR):
        raise ConfigError("g2o/TORO pose-graph files have no prior edges; this graph has "
                          f"{int(np.count_nonzero(g.kind == EdgeKind.PRIOR))}")
    fh.write(f"# written by rbench {__version__}: {g.n_poses} poses, {g.n_edges} edges"
             + (f", {g.n_outliers} labelled outliers" if g.n_outliers else "") + "\n")
    ids = g.ids
    d = g.tangent_dim
    if fmt == "g2o":
        vtag, etag = ("VERTEX_SE2", "EDGE_SE2") if g.dim == 2 else ("VERTEX_SE3:QUAT", "EDGE_SE3:QUAT")
        poses, meas = g.poses, g.measurements
        info_cols = matrix_to_upper(P.from_tangent(g.information, g.dim, "g2o"))
    else:
        vtag, etag = ("VERTEX2", "EDGE2") if g.dim == 2 else ("VERTEX3", "EDGE3")
        if g.dim == 2:
            poses, meas = g.poses, g.measurements
            info_cols = P.upper_to_toro2d_entries(
                matrix_to_upper(P.from_tangent(g.information, 2, "toro")))
        else:
            poses = _quat_pose_to_euler(g.poses)
            meas = _quat_pose_to_euler(g.measurements)
            info_cols = matrix_to_upper(P.from_tangent(g.information, 3, "toro"))
    for line in _rows(ids, poses):
        fh.write(f"{vtag} {line}\n")
    lines = _rows(ids[g.edge_i], ids[g.edge_j], meas, info_cols)
    flagged = g.is_outlier
    for k, line in enumerate(lines):
        if flagged[k]:
            fh.write(OUTLIER_MARKER + "\n")
        fh.write(f"{etag} {line}\n")
    if fmt == "g2o" and g.fixed.size:
        fh.write("FIX " + " ".join(str(int(i)) for i in ids[g.fixed]) + "\n")
    del d


def _quat_pose_to_euler(p: np.ndarray) -> np.ndarray:
    rpy = lie.rotmat_to_euler(lie.quat_to_rotmat(p[:, 3:]))
    return np.concatenate([p[:, :3], rpy], axis=1)

"""Trajectories in the TUM format, so that evo (``evo_ape tum ref.tum est.tum -a``) and
other tools read rbench's results.

A TUM file has one pose per line: ``timestamp tx ty tz qx qy qz qw`` (Sturm et al., IROS
2012; evo's ``file_interface.read_tum_trajectory_file``).  Pose graphs have no time, so the
timestamp is the vertex id (``graph.ids``), which keeps poses of two files of the same graph
associated one to one.  2D poses ``[x, y, θ]`` become ``z = 0`` and the quaternion of the
yaw θ.  Numbers are written in shortest round-trip form (``repr``): reading back gives the
same float64s.
"""
from __future__ import annotations

import os

import numpy as np

from rbench.numerics import lie
from rbench.errors import FormatError


def to_se3(dim: int, poses: np.ndarray) -> np.ndarray:
    """``(n, 7)`` ``[x, y, z, qx, qy, qz, qw]`` of ``poses`` (2D: z = 0, yaw quaternion)."""
    P = np.asarray(poses, float)
    if dim == 3:
        return P.copy()
    half = 0.5 * P[:, 2]
    z = np.zeros(P.shape[0])
    return np.column_stack([P[:, 0], P[:, 1], z, z, z, np.sin(half), np.cos(half)])


def dumps_tum(dim: int, poses: np.ndarray, stamps: np.ndarray) -> str:
    """The TUM text of ``poses`` with timestamps ``stamps``."""
    T = to_se3(dim, poses)
    stamps = np.asarray(stamps)
    lines = [" ".join(map(repr, [float(s), *row])) for s, row in zip(stamps.tolist(), T.tolist())]
    return "\n".join(lines) + ("\n" if lines else "")


def write_tum(path: str | os.PathLike, dim: int, poses: np.ndarray, stamps: np.ndarray) -> None:
    """Write ``poses`` (rbench vector form) to ``path`` in TUM format."""
    with open(path, "w", encoding="utf-8", newline="\n") as fh:
        fh.write(dumps_tum(dim, poses, stamps))


def read_tum(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """``(stamps, poses)`` of a TUM file; poses ``(n, 7)`` with unit quaternions."""
    rows = []
    with open(path, encoding="utf-8") as fh:
        for lineno, line in enumerate(fh, 1):
            s = line.strip()
            if not s or s.startswith("#"):
                continue
            parts = s.replace(",", " ").split()
            if len(parts) != 8:
                raise FormatError(str(path), lineno,
                                  f"a TUM line has 8 numbers (t x y z qx qy qz qw), got {len(parts)}")
            try:
                rows.append([float(p) for p in parts])
            except ValueError as exc:
                raise FormatError(str(path), lineno, f"not a number: {exc}") from None
    a = np.asarray(rows, float).reshape(-1, 8)
    return a[:, 0], np.concatenate([a[:, 1:4], lie.quat_normalize(a[:, 4:])], axis=1)

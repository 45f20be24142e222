"""The one in-memory pose-graph representation used by every part of rbench.

A :class:`PoseGraph` is a frozen bundle of NumPy arrays, for SE(2) and SE(3) alike.

Conventions (see :mod:`rbench.numerics.lie` and docs/conventions.md):

* ``poses`` are ``(n, 3)`` ``[x, y, theta]`` or ``(n, 7)`` ``[x, y, z, qx, qy, qz, qw]``.
* Edge ``e`` measures ``Z_e ~= X_i^-1 X_j``; its residual is ``r_e = Log(Z_e^-1 X_i^-1 X_j)``
  (tangent order translation first, rotation second) and ``information[e]`` is the inverse
  covariance of ``r_e``.  Loaders convert each file format's own parametrization into this one.
* ``kind`` is an :class:`EdgeKind`: odometry (file ids differ by exactly one), loop closure
  (any other pair) or prior (``i == j``; measurement is the absolute pose of ``i``).
* ``is_outlier`` is the ground-truth label: True only for edges an outlier injector added.
"""
from __future__ import annotations

import dataclasses
import hashlib
from enum import IntEnum
from typing import Any

import numpy as np

from rbench.numerics import lie
from rbench.errors import DatasetError


class EdgeKind(IntEnum):
    """Role of an edge.  Values are stored as ``int8`` in :attr:`PoseGraph.kind`."""

    ODOMETRY = 0
    LOOP = 1
    PRIOR = 2


def classify_edges(id_i: np.ndarray, id_j: np.ndarray) -> np.ndarray:
    """Edge kinds from the file ids of both ends: ``|id_i - id_j| == 1`` is odometry,
    ``id_i == id_j`` a prior, anything else a loop closure (the counting rule of the data
    folder's ``MANIFEST.md``, in ``RBENCH_DATA_PATH``)."""
    d = np.abs(np.asarray(id_i, dtype=np.int64) - np.asarray(id_j, dtype=np.int64))
    kind = np.full(d.shape, EdgeKind.LOOP, dtype=np.int8)
    kind[d == 1] = EdgeKind.ODOMETRY
    kind[d == 0] = EdgeKind.PRIOR
    return kind


@dataclasses.dataclass(frozen=True, eq=False)
class PoseGraph:
    """A pose graph held as arrays.  Construct through loaders, generators or
    :meth:`PoseGraph.build`; every invariant is checked on construction.

    Attributes
    ----------
    dim : int
        2 for SE(2), 3 for SE(3).
    ids : (n,) int64
        Vertex ids as in the source file, strictly increasing; index k is pose ``ids[k]``.
    poses : (n, 3) or (n, 7) float64
        Initial estimate (the file's vertices, or chained odometry for edge-only files).
    edge_i, edge_j : (m,) int64
        Contiguous vertex indices (not file ids) of each edge's two ends.
    measurements : (m, 3) or (m, 7) float64
        Relative pose ``Z_e``.
    information : (m, d, d) float64
        Symmetric positive-definite information of ``r_e`` (d = 3 or 6, translation first).
    kind : (m,) int8
        :class:`EdgeKind` values.
    is_outlier : (m,) bool
        Ground-truth outlier label.
    fixed : (k,) int64
        Indices of vertices held fixed (g2o ``FIX``); empty means "gauge chosen by solver".
    ground_truth : (n, 3) or (n, 7) float64 or None
        Reference poses where the dataset has them.
    name : str
        Dataset variant name or file name.
    meta : dict
        Free-form provenance (source path, format, dialect, notes).
    """

    dim: int
    ids: np.ndarray
    poses: np.ndarray
    edge_i: np.ndarray
    edge_j: np.ndarray
    measurements: np.ndarray
    information: np.ndarray
    kind: np.ndarray
    is_outlier: np.ndarray
    fixed: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, np.int64))
    ground_truth: np.ndarray | None = None
    name: str = ""
    meta: dict[str, Any] = dataclasses.field(default_factory=dict)

    # ------------------------------------------------------------------ construction
    def __post_init__(self):
        if self.dim not in (2, 3):
            raise DatasetError(f"dim must be 2 or 3, got {self.dim!r}")
        p, d = lie.pose_size(self.dim), lie.tangent_size(self.dim)
        conv = {
            "ids": np.int64, "poses": np.float64, "edge_i": np.int64, "edge_j": np.int64,
            "measurements": np.float64, "information": np.float64, "kind": np.int8,
            "is_outlier": np.bool_, "fixed": np.int64,
        }
        for field, dtype in conv.items():
            arr = np.ascontiguousarray(getattr(self, field), dtype=dtype)
            arr.setflags(write=False)
            object.__setattr__(self, field, arr)
        if self.ground_truth is not None:
            gt = np.ascontiguousarray(self.ground_truth, dtype=np.float64)
            gt.setflags(write=False)
            object.__setattr__(self, "ground_truth", gt)
        n, m = self.ids.shape[0], self.edge_i.shape[0]
        shapes = {
            "ids": (n,), "poses": (n, p), "edge_i": (m,), "edge_j": (m,),
            "measurements": (m, p), "information": (m, d, d), "kind": (m,), "is_outlier": (m,),
        }
        if self.ground_truth is not None:
            shapes["ground_truth"] = (n, p)
        for field, shape in shapes.items():
            if getattr(self, field).shape != shape:
                raise DatasetError(
                    f"{field} has shape {getattr(self, field).shape}, expected {shape}")
        if n and np.any(np.diff(self.ids) <= 0):
            raise DatasetError("ids must be strictly increasing")
        for field in ("edge_i", "edge_j", "fixed"):
            a = getattr(self, field)
            if a.size and (a.min() < 0 or a.max() >= n):
                raise DatasetError(f"{field} holds an index outside 0..{n - 1}")
        for field in ("poses", "measurements", "information"):
            if not np.all(np.isfinite(getattr(self, field))):
                raise DatasetError(f"{field} holds NaN or infinite values")
        bad = information_problems(self.information)
        if bad.size:
            raise DatasetError(
                f"information of edge {int(bad[0])} is not symmetric positive definite")
        prior = self.kind == EdgeKind.PRIOR
        if np.any(prior != (self.edge_i == self.edge_j)):
            raise DatasetError("an edge is a prior exactly when both ends are the same vertex")

    @classmethod
    def build(cls, dim, ids, poses, edge_i, edge_j, measurements, information, *,
              kind=None, is_outlier=None, **kw) -> "PoseGraph":
        """Construct with defaults: ``kind`` from the ids (:func:`classify_edges`),
        ``is_outlier`` all False."""
        ids = np.asarray(ids, dtype=np.int64)
        edge_i, edge_j = np.asarray(edge_i, np.int64), np.asarray(edge_j, np.int64)
        if kind is None:
            kind = classify_edges(ids[edge_i], ids[edge_j]) if edge_i.size else np.zeros(0)
        if is_outlier is None:
            is_outlier = np.zeros(edge_i.shape[0], dtype=bool)
        return cls(dim, ids, poses, edge_i, edge_j, measurements, information, kind,
                   is_outlier, **kw)

    def replace(self, **changes) -> "PoseGraph":
        """A copy with some fields replaced (re-validated)."""
        return dataclasses.replace(self, **changes)

    def edge_subset(self, keep, **changes) -> "PoseGraph":
        """A copy with only the edges ``keep`` (a mask or indices), in their order."""
        return self.replace(**{f: getattr(self, f)[keep] for f in (
            "edge_i", "edge_j", "measurements", "information", "kind", "is_outlier")},
            **changes)

    def with_edges(self, edge_i, edge_j, measurements, information, kind, is_outlier,
                   **changes) -> "PoseGraph":
        """A copy with the given edges appended after the existing ones."""
        return self.replace(
            edge_i=np.concatenate([self.edge_i, edge_i]),
            edge_j=np.concatenate([self.edge_j, edge_j]),
            measurements=np.concatenate([self.measurements, measurements]),
            information=np.concatenate([self.information, information]),
            kind=np.concatenate([self.kind, np.asarray(kind, np.int8)]),
            is_outlier=np.concatenate([self.is_outlier, np.asarray(is_outlier, bool)]),
            **changes,
        )

    # ------------------------------------------------------------------ views
    @property
    def n_poses(self) -> int:
        return int(self.ids.shape[0])

    @property
    def n_edges(self) -> int:
        return int(self.edge_i.shape[0])

    @property
    def loop_mask(self) -> np.ndarray:
        return self.kind == EdgeKind.LOOP

    @property
    def odometry_mask(self) -> np.ndarray:
        return self.kind == EdgeKind.ODOMETRY

    @property
    def n_loops(self) -> int:
        return int(np.count_nonzero(self.loop_mask))

    @property
    def n_outliers(self) -> int:
        return int(np.count_nonzero(self.is_outlier))

    @property
    def tangent_dim(self) -> int:
        return lie.tangent_size(self.dim)

    def residuals(self, poses: np.ndarray | None = None,
                  edges: np.ndarray | None = None) -> np.ndarray:
        """``r_e = Log(Z_e^-1 X_i^-1 X_j)`` for all edges (or the edge indices ``edges``),
        ``(m, d)``; priors use ``Log(Z_e^-1 X_i)``."""
        X = self.poses if poses is None else poses
        e = slice(None) if edges is None else edges
        ei, ej = self.edge_i[e], self.edge_j[e]
        rel = lie.between(self.dim, X[ei], X[ej])
        prior = self.kind[e] == EdgeKind.PRIOR
        if np.any(prior):
            rel = rel.copy()
            rel[prior] = X[ei[prior]]
        return lie.log(self.dim, lie.between(self.dim, self.measurements[e], rel))

    def mahalanobis_sq(self, poses: np.ndarray | None = None,
                       edges: np.ndarray | None = None) -> np.ndarray:
        """Squared whitened residual ``x^2 = r^T Omega r`` per edge (or of the edge indices
        ``edges``), ``(m,)``."""
        r = self.residuals(poses, edges)
        info = self.information if edges is None else self.information[edges]
        return np.einsum("ei,eij,ej->e", r, info, r)

    def summary(self) -> dict[str, Any]:
        """Counts shown by ``rbench datasets info`` (plain types, JSON-ready)."""
        return {
            "name": self.name, "dim": self.dim, "poses": self.n_poses, "edges": self.n_edges,
            "odometry": int(np.count_nonzero(self.odometry_mask)), "loop_closures": self.n_loops,
            "priors": int(np.count_nonzero(self.kind == EdgeKind.PRIOR)),
            "outliers": self.n_outliers, "fixed": [int(i) for i in self.ids[self.fixed]],
            "ground_truth": self.ground_truth is not None,
        }

    def content_hash(self, ground_truth: bool = True) -> str:
        """sha256 over every array and the dimension: identical graphs hash alike on any
        machine (arrays are hashed as little-endian bytes).  ``ground_truth=False`` leaves
        the ground truth out: the hash of what a file can hold."""
        h = hashlib.sha256(f"rbench-posegraph-v1 dim={self.dim}".encode())
        fields = ["ids", "poses", "edge_i", "edge_j", "measurements", "information", "kind",
                  "is_outlier", "fixed"]
        for f in fields:
            a = getattr(self, f)
            h.update(f.encode())
            h.update(np.ascontiguousarray(a, dtype=a.dtype.newbyteorder("<")).tobytes())
        if ground_truth and self.ground_truth is not None:
            h.update(b"ground_truth")
            h.update(np.ascontiguousarray(self.ground_truth, dtype="<f8").tobytes())
        return h.hexdigest()


def information_problems(info: np.ndarray, rtol: float = 1e-9) -> np.ndarray:
    """Indices of information matrices that are not symmetric positive definite.

    Symmetry is checked to ``rtol`` relative to the largest entry; definiteness by a
    Cholesky factorization written over the d <= 6 columns and vectorized over the leading
    axis (LAPACK's batched routine loops per matrix and is ~10x slower for 10^6 edges).
    """
    info = np.asarray(info, dtype=float)
    m = info.shape[0]
    if m == 0:
        return np.zeros(0, dtype=np.int64)
    d = info.shape[1]
    finite = np.all(np.isfinite(info), axis=(1, 2))
    A = np.where(finite[:, None, None], info, 0.0)
    scale = np.max(np.abs(A), axis=(1, 2))
    asym = np.max(np.abs(A - np.swapaxes(A, 1, 2)), axis=(1, 2)) > rtol * scale
    L = np.zeros_like(A)
    pd = np.ones(m, dtype=bool)
    for k in range(d):
        piv = A[:, k, k] - np.einsum("mj,mj->m", L[:, k, :k], L[:, k, :k])
        pd &= piv > 0
        diag = np.sqrt(np.where(pd, piv, 1.0))
        L[:, k, k] = diag
        if k + 1 < d:
            off = A[:, k + 1:, k] - np.einsum("mij,mj->mi", L[:, k + 1:, :k], L[:, k, :k])
            L[:, k + 1:, k] = off / diag[:, None]
    return np.flatnonzero(~finite | asym | ~pd)

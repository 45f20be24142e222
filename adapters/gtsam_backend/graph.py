"""Build GTSAM problems from an rbench :class:`~rbench.graph.model.PoseGraph`, exactly.

rbench's graph is the single source of truth: GTSAM never reads the file (``gtsam.readG2o``
treats g2o's 3D rotation information differently, see docs/formats.md "Why not gtsam.readG2o").

Conventions, and why the built problem is rbench's problem bit for bit
------------------------------------------------------------------------
* Keys are vertex indices ``0 .. n-1`` (no ``gtsam.symbol``).
* Edge ``e`` becomes ``BetweenFactorPose2/Pose3(i, j, Z_e)``, whose error is
  ``Logmap(Z_e^-1 X_i^-1 X_j)`` -- rbench's residual -- with the true log map and right
  perturbations (checked to 1e-10 relative by ``tests/test_gtsam_backend.py``).  A prior
  edge (``i == j``) becomes ``PriorFactorPose*(i, Z_e)`` with error ``Logmap(Z_e^-1 X_i)``.
* The noise model is ``noiseModel.Gaussian.Information(Omega')`` where ``Omega'`` is
  rbench's information permuted to GTSAM's tangent order: Pose2 is ``(x, y, theta)`` as in
  rbench (no permutation); Pose3 is ``(omega, rho)``, rotation first, so rows and columns are
  permuted by ``[3, 4, 5, 0, 1, 2]``.  ``factor.error = 1/2 r^T Omega r``.
* Factor slots: edge ``e`` is slot ``e`` (edges are added first, in rbench order); gauge
  factors follow; the dict returned by :func:`build` records both.

Gauge
-----
The vertices in ``graph.fixed`` are held fixed, or vertex 0 when ``fixed`` is empty and the
graph has no prior edges (a graph with priors is already anchored; nothing is added).

``gauge="prior"`` (default) adds ``PriorFactorPose*(k, X_k)`` with isotropic sigma
``gauge_sigma`` (:data:`GAUGE_SIGMA` = 1e-8): what GTSAM's own examples
(``Pose2SLAMExample_g2o.py``, ``Pose3SLAMExample_g2o.py``: a tight ``PriorFactor`` on the
first pose) and its users do, so that the adapter times GTSAM as GTSAM is used.  Between
factors are invariant under a global transformation, so the prior's residual is zero at the
optimum whatever its sigma: same optimum, same cost as holding the pose exactly
(``tests/test_gtsam_backend.py`` checks it against ``"equality"``; the poses differ only
along the optima's flat directions), and an ordinary ``NoiseModelFactor`` that every GTSAM
optimizer, GNC included (as a known inlier, :func:`solve.solve_gnc`), treats alike.
``benchmarks/fairness.py`` times it against ``readG2o`` + the examples' prior (BENCHMARKS.md
"Fairness").

Alternatives, kept for comparison:

* ``"equality"``: ``NonlinearEqualityPose*(k, X_k)``: the pose is held exactly (its
  linearization is a hard constraint; presumably the clique holding it is eliminated by QR
  instead of Cholesky).  Pose 0 moves by exactly 0.0 under LM, GN and GNC.  The former
  default; not what GTSAM users write, and under many outliers far slower to eliminate
  (BENCHMARKS.md "Fairness" and "Time per iteration" have the measurements).
* ``"constrained"``: ``PriorFactor`` with ``noiseModel.Constrained.All``: identical to
  ``"equality"`` under LM/GN (same linearization), **but not under GNC**: GNC rebuilds each
  noise model as ``Gaussian.Information(w * information)``, which loses the constraint
  (pose 0 drifts); :func:`solve.solve_gnc` refuses it.
* ``"none"``: no gauge factor; LM's damping keeps the problem solvable, but pose 0 drifts
  and LM stops a little earlier.
"""
from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gtsam
import numpy as np

from rbench.numerics import lie
from rbench.errors import ConfigError
from rbench.graph.model import EdgeKind, PoseGraph

__all__ = ["GAUGES", "GAUGE_SIGMA", "POSE3_PERM", "build", "edge_errors", "gauge_vertices",
           "gtsam_information", "initial_values", "poses_from_values", "rbench_cost"]

GAUGES = ("prior", "equality", "constrained", "none")
#: Isotropic sigma (metres and radians) of the ``"prior"`` gauge factor.
GAUGE_SIGMA = 1e-8
#: rbench tangent index of each GTSAM Pose3 tangent index: GTSAM ``(omega, rho)``.
POSE3_PERM = np.array([3, 4, 5, 0, 1, 2])


# ----------------------------------------------------------------------------- conversions
def gtsam_information(dim: int, information: np.ndarray) -> np.ndarray:
    """rbench information matrices ``(..., d, d)`` in GTSAM's tangent order."""
    info = np.asarray(information, dtype=float)
    if dim == 2:
        return info
    return info[..., POSE3_PERM[:, None], POSE3_PERM[None, :]]


def _pose2(p) -> "gtsam.Pose2":
    return gtsam.Pose2(float(p[0]), float(p[1]), float(p[2]))


def _pose3(p) -> "gtsam.Pose3":
    q = p[3:] / np.linalg.norm(p[3:])
    rot = gtsam.Rot3.Quaternion(float(q[3]), float(q[0]), float(q[1]), float(q[2]))
    return gtsam.Pose3(rot, np.asarray(p[:3], dtype=float))


def _to_pose(dim: int):
    return _pose2 if dim == 2 else _pose3


def initial_values(graph: PoseGraph, poses: np.ndarray | None = None) -> "gtsam.Values":
    """``gtsam.Values`` holding ``poses`` (default ``graph.poses``) under keys ``0 .. n-1``;
    quaternions are normalized."""
    P = graph.poses if poses is None else np.asarray(poses, dtype=float)
    to_pose = _to_pose(graph.dim)
    values = gtsam.Values()
    for k in range(P.shape[0]):
        values.insert(k, to_pose(P[k]))
    return values


def poses_from_values(values: "gtsam.Values", dim: int, n: int) -> np.ndarray:
    """Poses ``0 .. n-1`` of ``values`` in rbench's vector form: ``(n, 3)`` ``[x, y, theta]``
    or ``(n, 7)`` ``[x, y, z, qx, qy, qz, qw]`` (``qw >= 0``).  Keys with a symbol
    character (``gtsam.symbol``: the switches of :mod:`.switchable`) are not poses."""
    keys = np.asarray(values.keys(), dtype=np.uint64)
    keys = keys[(keys >> np.uint64(56)) == 0].astype(np.int64)
    if keys.shape[0] != n or np.any(np.sort(keys) != np.arange(n)):
        raise ValueError(f"values must hold exactly the keys 0..{n - 1}")
    if dim == 2:
        # extractPose2 returns the rows in key order: [x, y, theta]
        return np.ascontiguousarray(gtsam.utilities.extractPose2(values), dtype=float)
    # extractPose3 rows (key order): the rotation matrix row-major (r11 r12 r13 r21 ...), then t
    M = np.asarray(gtsam.utilities.extractPose3(values), dtype=float)
    R = M[:, :9].reshape(n, 3, 3)
    return np.concatenate([M[:, 9:12], lie.rotmat_to_quat(R)], axis=1)


def rbench_cost(graph: PoseGraph, poses: np.ndarray | None = None) -> float:
    """rbench's least-squares cost in GTSAM's ½ convention: ``1/2 sum_e r_e^T Omega_e r_e``."""
    return 0.5 * float(np.sum(graph.mahalanobis_sq(poses)))


# ----------------------------------------------------------------------------- building
def gauge_vertices(graph: PoseGraph) -> np.ndarray:
    """Vertices the gauge factors hold: ``graph.fixed``, else ``[0]`` unless the graph has
    prior edges (then none)."""
    if graph.fixed.size:
        return np.unique(graph.fixed)
    if graph.n_poses == 0 or np.any(graph.kind == EdgeKind.PRIOR):
        return np.zeros(0, np.int64)
    return np.zeros(1, np.int64)


def _robust_mask(graph: PoseGraph, robust) -> tuple[Any, np.ndarray]:
    """``(mEstimator, mask)`` from ``robust``: ``None``, an mEstimator (applied to loop
    closures) or a ``(mEstimator, mask)`` tuple (mask over edges, bool or indices; ``None``
    means loop closures)."""
    if robust is None:
        return None, np.zeros(graph.n_edges, bool)
    if isinstance(robust, tuple):
        if len(robust) != 2:
            raise ConfigError("robust must be an mEstimator or a (mEstimator, mask) tuple")
        mest, mask = robust
    else:
        mest, mask = robust, None
    if mask is None:
        mask = graph.loop_mask
    mask = np.asarray(mask)
    if mask.dtype != bool:
        idx = mask.astype(np.int64)
        mask = np.zeros(graph.n_edges, bool)
        mask[idx] = True
    if mask.shape != (graph.n_edges,):
        raise ConfigError(f"robust mask has shape {mask.shape}, expected ({graph.n_edges},)")
    return mest, mask


def build(graph: PoseGraph, *, robust=None, gauge: str = "prior",
          poses: np.ndarray | None = None, gauge_sigma: float = GAUGE_SIGMA) -> tuple["gtsam.NonlinearFactorGraph",
                                                     "gtsam.Values", dict]:
    """The GTSAM factor graph, initial values and slot bookkeeping of ``graph``.

    Parameters
    ----------
    graph : PoseGraph
    robust : None, mEstimator, or (mEstimator, mask)
        Wrap the noise of the masked edges (default: loop closures) in
        ``noiseModel.Robust.Create(mEstimator, gaussian)``.
    gauge : {"prior", "equality", "constrained", "none"}
        How the gauge vertices (:func:`gauge_vertices`) are held (module docstring).
    poses : array, optional
        Initial values (default ``graph.poses``); the gauge holds these values.
    gauge_sigma : float
        Sigma of the ``"prior"`` gauge.

    Returns
    -------
    factor_graph, values, info
        ``info`` keys: ``edge_slots`` (m,) slot of each edge; ``gauge_slots`` slots of the
        gauge factors; ``gauge_vertices``; ``gauge``; ``gauge_sigma``; ``robust_mask`` (m,)
        bool; ``dim``; ``n_poses``.
    """
    if gauge not in GAUGES:
        raise ConfigError(f"gauge must be one of {', '.join(GAUGES)}, got {gauge!r}")
    dim, m = graph.dim, graph.n_edges
    P = graph.poses if poses is None else np.asarray(poses, dtype=float)
    values = initial_values(graph, P)
    to_pose = _to_pose(dim)
    if dim == 2:
        Between, Prior, Equality = (gtsam.BetweenFactorPose2, gtsam.PriorFactorPose2,
                                    gtsam.NonlinearEqualityPose2)
    else:
        Between, Prior, Equality = (gtsam.BetweenFactorPose3, gtsam.PriorFactorPose3,
                                    gtsam.NonlinearEqualityPose3)
    mest, rmask = _robust_mask(graph, robust)
    info_g = gtsam_information(dim, graph.information)
    prior = graph.kind == EdgeKind.PRIOR
    fg = gtsam.NonlinearFactorGraph()
    Information = gtsam.noiseModel.Gaussian.Information
    Robust = gtsam.noiseModel.Robust.Create
    for e in range(m):
        noise = Information(info_g[e])
        if rmask[e]:
            noise = Robust(mest, noise)
        i, j, Z = int(graph.edge_i[e]), int(graph.edge_j[e]), to_pose(graph.measurements[e])
        fg.add(Prior(i, Z, noise) if prior[e] else Between(i, j, Z, noise))
    gv = gauge_vertices(graph)
    d = graph.tangent_dim
    gauge_slots = []
    if gauge != "none":
        if gauge == "prior":
            gnoise = gtsam.noiseModel.Isotropic.Sigma(d, float(gauge_sigma))
        elif gauge == "constrained":
            gnoise = gtsam.noiseModel.Constrained.All(d)
        for k in gv:
            gauge_slots.append(fg.size())
            X = to_pose(P[int(k)])
            fg.add(Equality(int(k), X) if gauge == "equality" else Prior(int(k), X, gnoise))
    info = {
        "edge_slots": np.arange(m, dtype=np.int64),
        "gauge_slots": np.asarray(gauge_slots, dtype=np.int64),
        "gauge_vertices": gv,
        "gauge": gauge,
        "gauge_sigma": float(gauge_sigma) if gauge == "prior" else (0.0 if gauge != "none" else None),
        "robust_mask": rmask,
        "dim": dim,
        "n_poses": graph.n_poses,
    }
    return fg, values, info


def edge_errors(factor_graph: "gtsam.NonlinearFactorGraph", values: "gtsam.Values",
                slots: Sequence[int]) -> np.ndarray:
    """``factor.error(values)`` of the given slots (½x² for Gaussian noise)."""
    return np.array([factor_graph.at(int(s)).error(values) for s in slots], dtype=float)

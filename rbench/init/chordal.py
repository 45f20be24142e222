"""Chordal initialization of a pose graph, plain and robust (GNC-TLS), as sparse linear
least squares.

Chordal (Carlone, Tron, Daniilidis, Dellaert, "Initialization techniques for 3D SLAM: a
survey on rotation estimation and its use in pose graph optimization", ICRA 2015):

1. **Rotations** by the chordal relaxation: minimise ``sum_e w_e ||R_j - R_i Z_e||_F^2``
   over unconstrained ``d x d`` matrices (``Z_e`` the measured relative rotation), the
   anchor's rotation held at its value, then project every block onto SO(d) by SVD
   (``U diag(1, .., det(U V^T)) V^T``).  Row ``r`` of ``R_j - R_i Z`` is
   ``u_j - Z^T u_i`` with ``u`` row ``r`` of R transposed, so the ``d^2 n`` unknowns split
   into ``d`` systems sharing one matrix: one factorization, ``d`` right-hand sides.
   Weight: ``w_e = tr(Omega_rr) / (2 d_r)``, half the mean diagonal of the edge's rotation
   information block (``d_r`` = 1 or 3 rotation dof).  With it ``w_e ||R_j - R_i Z||_F^2``
   is, to second order in the angle, ``r_rot^T Omega_rr r_rot`` for isotropic rotation
   information (``||R(theta) - I||_F^2 ~= 2 theta^2``): the chordal cost is in the same
   squared-sigma units as rbench's ``x^2``.  GTSAM's ``InitializePose3`` differs in two
   ways: its weight is ``sqrt(Omega_00)`` (its noise model's whitened first rotation
   axis), and its anchor is soft -- an extra key with a unit-precision prior in the
   relaxed problem, tied to pose 0 by the converted prior factor -- so its relaxed
   matrices shrink against the edges' larger precisions.  With GTSAM's weights and the
   information scaled down until its anchor is effectively hard, the two solve the same
   linear problem (``tests/test_initial_guess.py`` checks both cases on sphere2500).
2. **Translations** with the rotations fixed: minimise
   ``sum_e e_e^T Q Omega_tt Q^T e_e`` with ``e_e = t_j - t_i - R_i t_e`` and
   ``Q = R_i Z_R`` (the translation residual's frame, so ``Omega_tt`` -- the translation
   block of the edge's information -- weighs it as the residual ``r_e`` does to first
   order).

Priors (``i == j``, measurement the absolute pose) enter as ``R_i = Z_R`` and
``t_i = Z_t``.  The gauge is the NumPy engine's: ``graph.fixed`` if any, else pose 0,
held at their poses in ``graph.poses``.

Robust chordal (:func:`robust_chordal`): graduated non-convexity with the truncated
least-squares loss (Yang, Antonante, Tzoumas, Carlone, RA-L 2020; :mod:`rbench.robust.gnc`) with
the chordal initialization as its non-minimal inner solver: each outer iteration weighs
the loop closures by GNC-TLS on their full ``x^2 = r^T Omega r`` at the current chordal
poses against ``chi2.ppf(prob, d)``, and solves both weighted linear stages again
(odometry and priors are known inliers, weight 1, as in rbench's GNC).  Why the full
``x^2`` and not GNC on the rotation stage alone: where the rotation information is weak
(M3500) random outlier rotations often pass the rotation gate, the rotation-only TLS
problem has a better minimum than the truth and GNC finds it (outliers accepted, true
loop closures rejected), whereas the full residual, translations included, separates
them.  Nor PCM (:mod:`rbench.robust.pcm`) in front of plain chordal: its odometry-propagated
covariances are wide on the same graphs, it keeps many outliers, which pull the chordal
poses far off, and it costs more than this.  The measurements behind both choices and
behind the default ``prob``: BENCHMARKS.md "Initial guess".
"""
from __future__ import annotations

import dataclasses

import numpy as np
import scipy.sparse as sp
from scipy.sparse import csgraph

from rbench.robust import gnc
from rbench.numerics import block_pattern, chi2, lie
from rbench.errors import ConfigError
from rbench.numerics.linsolve import SPDSolver, pcg
from rbench.graph.model import EdgeKind, PoseGraph


def anchors(graph: PoseGraph) -> np.ndarray:
    """The poses held at their values: ``graph.fixed``, else pose 0 (the NumPy engine's
    gauge)."""
    return np.unique(graph.fixed) if graph.fixed.size else np.zeros(1, np.int64)


def check_connected(graph: PoseGraph, use: np.ndarray, what: str, edges: str = "edges") -> None:
    """ConfigError unless the edges ``use`` tie every pose to an anchor or a prior
    (``edges`` names them in the message)."""
    between = use & (graph.edge_i != graph.edge_j)
    n = graph.n_poses
    A = sp.coo_matrix((np.ones(int(between.sum())), (graph.edge_i[between],
                                                       graph.edge_j[between])), shape=(n, n))
    ncomp, label = csgraph.connected_components(A, directed=False)
    held = np.zeros(ncomp, bool)
    held[label[anchors(graph)]] = True
    held[label[graph.edge_i[use & ~between]]] = True
    if not held.all():
        free = int(np.count_nonzero(~held[label]))
        raise ConfigError(f"init {what}: the {edges} of {graph.name or 'the graph'} leave "
                          f"{free} poses unconnected to the first pose ({ncomp} parts)")


#: conjugate-gradient iterations :meth:`LinearLSQ.solve` tries before it factors instead:
#: enough for robust chordal's all-edges solve under many random outliers (a nearly dense
#: factor), too few for a graph that is mostly its odometry chain (a cheap factor); the
#: measurement: BENCHMARKS.md "Robust chordal: the weight floor and the all-edges solve"
PCG_MAXITER = 80


class LinearLSQ:
    """``min sum_e w_e (A_e x_i + B_e x_j - c_e)^T W_e (A_e x_i + B_e x_j - c_e)`` over
    per-pose unknowns ``x_v`` of size k (``r`` right-hand-side columns), the anchors'
    ``x`` given.  The normal equations of the free poses are filled block-sparse, vectorized
    over edges, from the edges of non-zero weight only (random outlier loop closures cause
    most of the factor's fill): their CSC pattern, and each block entry's slot in it, is
    built once per such edge set (:func:`rbench.numerics.block_pattern.build_pattern`; GNC
    keeps the set for several outer iterations, and the rotation and translation stages
    share it), so a solve is one ``np.bincount`` and a numeric factorization.  One
    :class:`~rbench.numerics.linsolve.SPDSolver` is kept so that solves on an unchanged
    pattern reuse the symbolic analysis."""

    def __init__(self, n: int, k: int, edge_i: np.ndarray, edge_j: np.ndarray,
                 fixed: np.ndarray):
        self.n, self.k = n, k
        self.ei, self.ej = edge_i, edge_j
        self.fixed_poses = np.asarray(fixed, np.int64)
        self.var = block_pattern.free_index(n, self.fixed_poses)
        self.n_free = int(np.count_nonzero(self.var >= 0))
        self.free_rows = (np.flatnonzero(self.var >= 0)[:, None] * k + np.arange(k)).ravel()
        self._on: np.ndarray | None = None            # edge set of the kept pattern
        self._pattern: block_pattern.Pattern | None = None
        self.solver = SPDSolver("auto")

    def _pattern_for(self, on: np.ndarray) -> block_pattern.Pattern:
        """The pattern of the edges ``on``, kept while they stay the same."""
        if self._on is None or not np.array_equal(self._on, on):
            self._pattern = block_pattern.build_pattern(self.var, self.ei, self.ej,
                                                        np.flatnonzero(on), self.k)
            self._on = on.copy()
        return self._pattern

    def solve(self, A: np.ndarray, B: np.ndarray, W: np.ndarray, c: np.ndarray,
              x_fixed: np.ndarray, weights: np.ndarray | None = None,
              whole: np.ndarray | None = None, cg: int = PCG_MAXITER) -> np.ndarray:
        """``x (n, k, r)`` given ``A, B, W (m, k, k)``, ``c (m, k, r)``, the anchors'
        values ``x_fixed (n_fixed, k, r)`` and per-edge ``weights`` (default 1).

        ``whole`` (a mask over the edges) asks for conjugate gradients first
        (:func:`~rbench.numerics.linsolve.pcg`), preconditioned by the system of the
        ``whole`` edges plus only the diagonal blocks of the others; when it does not
        converge within ``cg`` iterations the system is factored as without."""
        on = np.ones(A.shape[0], bool) if weights is None else weights > 0
        W = W[on] if weights is None else weights[on, None, None] * W[on]
        A, B, c = A[on], B[on], c[on]
        At, Bt = np.swapaxes(A, 1, 2) @ W, np.swapaxes(B, 1, 2) @ W
        blocks = np.stack([At @ A, At @ B, Bt @ A, Bt @ B], axis=1)   # ii, ij, ji, jj
        return self.solve_normal(on, blocks, At @ c, Bt @ c, x_fixed,
                                 None if whole is None else whole[on], cg)

    def solve_normal(self, on: np.ndarray, blocks: np.ndarray, gi: np.ndarray,
                     gj: np.ndarray, x_fixed: np.ndarray, whole: np.ndarray | None = None,
                     cg: int = PCG_MAXITER) -> np.ndarray:
        """:meth:`solve` from the normal equations' parts of the edges ``on`` (a mask over
        the edges), weights applied: ``blocks (m_on, 4, k, k)`` = ``A^T W A, A^T W B,
        B^T W A, B^T W B`` and ``gi, gj (m_on, k, r)`` = ``A^T W c, B^T W c``, for a caller
        that has them cheaper than from ``A, B, W`` (:class:`Chordal`'s stages: rotation
        blocks that only scale with the weights, translation ``A, B`` that are +-I).
        ``whole``: a mask over the edges ``on``.  ``gi`` and ``gj`` are modified."""
        p = self._pattern_for(on)
        vi, vj = p.var_i, p.var_j
        data = np.bincount(p.slots.ravel(), weights=blocks.ravel(),
                           minlength=p.nnz + 1)[:p.nnz]
        N = self.n_free * self.k
        H = sp.csc_matrix((data, p.indices, p.indptr), shape=(N, N))
        H.has_sorted_indices = True       # by construction
        # right-hand side of the free poses: A^T W c and B^T W c, less the anchors' coupling
        r = gi.shape[2]
        xa = np.zeros((self.n, self.k, r))
        xa[self.fixed_poses] = x_fixed
        ij, ji = (vi >= 0) & (vj < 0), (vj >= 0) & (vi < 0)
        gi[ij] -= blocks[ij, 1] @ xa[self.ej[on][ij]]
        gj[ji] -= blocks[ji, 2] @ xa[self.ei[on][ji]]
        rows = p.row_slots[:, :, None] * r + np.arange(r)       # spare bin: N (fixed end)
        rhs = np.bincount(rows.ravel(), weights=np.concatenate([gi, gj], axis=1).ravel(),
                          minlength=(N + 1) * r)[:N * r].reshape(N, r)
        xf = None
        if whole is not None:
            xf = pcg(H, rhs, SPDSolver("auto"), self._preconditioner(vi, vj, blocks, whole),
                     maxiter=cg)
        if xf is None:
            xf = self.solver.solve(H, rhs)
        x = xa.reshape(self.n * self.k, -1)
        x[self.free_rows] = xf
        return x.reshape(self.n, self.k, -1)

    def _preconditioner(self, vi: np.ndarray, vj: np.ndarray, blocks: np.ndarray,
                        whole: np.ndarray) -> sp.csc_matrix:
        """The system of the ``whole`` edges plus the diagonal blocks of the others (a
        sparse factor however many loop closures there are), on its own pattern."""
        k = self.k
        rb, cb = np.stack([vi, vi, vj, vj], 1), np.stack([vi, vj, vi, vj], 1)   # (m, 4)
        shape = rb.shape + (k, k)
        rows = np.broadcast_to(rb[:, :, None, None] * k + np.arange(k)[:, None], shape)
        cols = np.broadcast_to(cb[:, :, None, None] * k + np.arange(k), shape)
        keep = np.broadcast_to(((rb >= 0) & (cb >= 0))[:, :, None, None], shape).copy()
        keep[~whole, 1:3] = False
        N = self.n_free * k
        P = sp.csc_matrix((blocks[keep], (rows[keep], cols[keep])), shape=(N, N))
        P.sort_indices()
        return P


def project_rotations(M: np.ndarray) -> np.ndarray:
    """The nearest rotations (Frobenius) of ``(n, d, d)`` matrices: in 2D in closed form
    (the angle ``atan2(m10 - m01, m00 + m11)``, ~10x faster than the SVD), in 3D by
    batched SVD."""
    if M.shape[-1] == 2:
        th = np.arctan2(M[:, 1, 0] - M[:, 0, 1], M[:, 0, 0] + M[:, 1, 1])
        c, s = np.cos(th), np.sin(th)
        return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)
    U, _, Vt = np.linalg.svd(M)
    s = np.sign(np.linalg.det(U @ Vt))
    U[..., -1] *= s[:, None]
    return U @ Vt


@dataclasses.dataclass
class Chordal:
    """The two stages of one graph (edges ``use``), reusable across GNC's weighted
    solves: :meth:`rotations` and :meth:`translations` take per-edge weights."""

    graph: PoseGraph
    use: np.ndarray

    def __post_init__(self):
        g, e = self.graph, np.flatnonzero(self.use)
        self.e, self.d = e, g.dim
        self.prior = g.kind[e] == EdgeKind.PRIOR
        self.ei, self.ej = g.edge_i[e], g.edge_j[e]
        t = g.dim
        info = g.information[e]
        self.w_rot = np.trace(info[:, t:, t:], axis1=1, axis2=2) / (2 * (info.shape[1] - t))
        self.info_tt = info[:, :t, :t]
        self.Z_R = lie.rotation_matrices(t, g.measurements[e])
        self.Z_t = lie.translations(t, g.measurements[e])
        self.fix = anchors(g)
        X0 = np.asarray(g.poses, float)[self.fix]
        self.R_fix, self.t_fix = lie.rotation_matrices(t, X0), lie.translations(t, X0)
        self.lsq = LinearLSQ(g.n_poses, t, self.ei, self.ej, self.fix)
        eye = np.broadcast_to(np.eye(t), self.Z_R.shape)
        # rotation rows: u_j - Z^T u_i = 0; prior: u_i = Z_R^T (row r of Z_R)
        self.A_rot = np.where(self.prior[:, None, None], eye, -np.swapaxes(self.Z_R, 1, 2))
        self.B_rot = np.where(self.prior[:, None, None], 0.0, eye)
        self.c_rot = np.where(self.prior[:, None, None], np.swapaxes(self.Z_R, 1, 2), 0.0)
        self._rot: tuple[np.ndarray, ...] | None = None    # rotation stage's normal parts
        self._rot_w: np.ndarray | None = None               # ... for these weights

    def rotations(self, weights: np.ndarray | None = None,
                  whole: np.ndarray | None = None, cg: int = PCG_MAXITER) -> np.ndarray:
        """Rotation matrices ``(n, d, d)``: the chordal relaxation, projected (``whole``:
        :meth:`LinearLSQ.solve`).  Its normal equations' blocks do not depend on the
        estimate, only scale with the weights: they are formed once."""
        if self._rot is None or self._rot_w is not self.w_rot:     # w_rot may be replaced
            self._rot_w = self.w_rot
            W = self.w_rot[:, None, None] * np.eye(self.d)
            At, Bt = np.swapaxes(self.A_rot, 1, 2) @ W, np.swapaxes(self.B_rot, 1, 2) @ W
            self._rot = (np.stack([At @ self.A_rot, At @ self.B_rot, Bt @ self.A_rot,
                                   Bt @ self.B_rot], axis=1), At @ self.c_rot, Bt @ self.c_rot)
        on, s = self._on(weights)
        blocks, gi, gj = (a[on] for a in self._rot)
        if s is not None:
            blocks, gi, gj = s[:, None, None, None] * blocks, s[:, None, None] * gi, \
                s[:, None, None] * gj
        U = self.lsq.solve_normal(on, blocks, gi, gj, np.swapaxes(self.R_fix, 1, 2),
                                  None if whole is None else whole[on], cg)
        return project_rotations(np.swapaxes(U, 1, 2))

    def _on(self, weights: np.ndarray | None):
        """The edges in a weighted solve (weight > 0) and their weights (None: all, 1)."""
        if weights is None:
            return np.ones(self.e.size, bool), None
        on = weights > 0
        return on, weights[on]

    def translations(self, R: np.ndarray, weights: np.ndarray | None = None,
                     whole: np.ndarray | None = None, cg: int = PCG_MAXITER) -> np.ndarray:
        """Translations ``(n, d)`` with the rotations ``R`` fixed (``whole``:
        :meth:`LinearLSQ.solve`).  ``A = -I, B = I`` (a prior: ``A = I, B = 0``), so the
        normal equations' blocks are ``+-W`` and are formed on the solve's edges only."""
        on, s = self._on(weights)
        prior, ei = self.prior[on], self.ei[on]
        Z_R, Z_t = self.Z_R[on], self.Z_t[on]
        Q = np.where(prior[:, None, None], Z_R, R[ei] @ Z_R)      # the residual's frame
        W = Q @ self.info_tt[on] @ np.swapaxes(Q, 1, 2)
        if s is not None:
            W *= s[:, None, None]
        target = np.where(prior[:, None], Z_t, np.einsum("eab,eb->ea", R[ei], Z_t))
        Wc = np.einsum("eab,eb->ea", W, target)[:, :, None]
        a = np.where(prior, 1.0, -1.0)[:, None, None]            # A = a I, B = b I
        b = np.where(prior, 0.0, 1.0)[:, None, None]
        bW = b * W
        blocks = np.stack([W, -bW, -bW, bW], axis=1)             # a^2 = 1, ab = -b, b^2 = b
        x = self.lsq.solve_normal(on, blocks, a * Wc, b * Wc, self.t_fix[:, :, None],
                                  None if whole is None else whole[on], cg)
        return x[:, :, 0]

    def poses(self, R: np.ndarray, t: np.ndarray) -> np.ndarray:
        T = np.zeros((R.shape[0], self.d + 1, self.d + 1))
        T[:, :self.d, :self.d], T[:, :self.d, self.d], T[:, self.d, self.d] = R, t, 1.0
        return lie.from_matrix(self.d, T)


def chordal(graph: PoseGraph, use: np.ndarray) -> np.ndarray:
    """Chordal initialization (module doc) from the edges ``use``: poses ``(n, p)``."""
    check_connected(graph, use, "chordal")
    c = Chordal(graph, use)
    R = c.rotations()
    return c.poses(R, c.translations(R))


#: a loop closure's GNC weight below this counts as 0 in robust chordal's linear solves
#: (:class:`RobustParams`)
WEIGHT_FLOOR = 1e-3


@dataclasses.dataclass(frozen=True)
class RobustParams:
    """``prob``: chi-square probability of the TLS threshold ``cbar2 = chi2.ppf(prob, d)``
    on the edge's full ``x^2``; ``step``: GNC's factor on mu per outer iteration;
    ``max_outer``: cap on the outer iterations; ``cg``: conjugate-gradient iterations
    the first, all-edges solve tries before it factors (:data:`PCG_MAXITER`; 0: factored);
    ``floor``: a loop closure whose weight is below it is left out of the linear solves (its weight is still recomputed from its
    residual every outer iteration, so it comes back when the estimate moves to it).

    Why the floor: GNC's first control parameter comes from the largest residual of the
    all-edges solve, so for many outer iterations nearly every loop closure has a small but
    non-zero weight, and every outlier among them fills in the factor (M3500 at 80 % random
    outliers: 9770 loop closures, ~14 above 1e-3 after the first solve, yet all 9770 in the
    system).  Edges that weak hardly move the solution and cost most of the time.  With the
    floor at 1e-3 the start is the same or better (an outlier the solve without it kept is
    rejected) on the instances measured, at a fraction of the time; 1e-2 is too high (true
    loop closures are lost on sphere2500).  The measurements: BENCHMARKS.md "Robust
    chordal: the weight floor and the all-edges solve"; ``robust-chordal?floor=0`` is the
    solve without it."""

    prob: float = 0.9999
    step: float = 1.4
    max_outer: int = 100
    floor: float = WEIGHT_FLOOR
    cg: int = PCG_MAXITER


def robust_chordal(graph: PoseGraph, use: np.ndarray, params: RobustParams):
    """GNC-TLS with the chordal initialization as its inner solver (module doc) from the
    edges ``use``.  Returns the poses and an info dict: ``gnc_outer`` iterations,
    ``rejected`` loop closures (final weight < 0.5) and ``weights`` over every graph edge
    (0 for unused ones).

    Two departures from :func:`rbench.robust.gnc.run`, both for the first, all-edges chordal
    solve, whose loop-closure residuals are huge under gross outliers (true loop closures'
    too, the estimate being pulled off): ``mu0`` is not clamped at
    :data:`rbench.robust.gnc.MU_MIN` (at the clamp all those edges would start at weight 0 and
    never recover), and the weights count as converged only when exactly binary (every
    ``x^2`` outside GNC's band; at such a small ``mu`` every loop closure's weight is
    below the usual 1e-4 tolerance without being decided).  That first solve, every
    outlier in it, is tried by conjugate gradients first (:meth:`LinearLSQ.solve`'s
    ``whole``: the odometry and priors; why: BENCHMARKS.md "Robust chordal: the weight
    floor and the all-edges solve"); the later ones, on the floor's edges, are factored."""
    check_connected(graph, use & ~graph.loop_mask, "robust-chordal",
                    "odometry edges and priors (the loop closures may all be rejected)")
    c = Chordal(graph, use)
    robust = graph.kind[c.e] == EdgeKind.LOOP
    cbar2 = float(chi2.ppf(params.prob, graph.tangent_dim))
    loops = c.e[robust]

    def solve(w, whole=None):
        w = np.where(robust & (w < params.floor), 0.0, w)    # RobustParams: the floor
        R = c.rotations(w, whole, params.cg)
        X = c.poses(R, c.translations(R, w, whole, params.cg))
        return X, graph.mahalanobis_sq(X, loops)      # only the weighed edges' x^2

    w = np.ones(c.e.size)
    X, x2 = solve(w, whole=~robust)    # every outlier in: conjugate gradients first
    mu = gnc.initial_mu("tls", x2, cbar2, mu_min=0.0)
    outer = 0
    while mu is not None and outer < params.max_outer:
        outer += 1
        w[robust] = gnc.weights("tls", x2, mu, cbar2)
        X, x2 = solve(w)
        if gnc.converged("tls", w[robust], mu, weights_tol=0.0):
            break
        mu = gnc.update_mu("tls", mu, params.step)
    weights = np.zeros(graph.n_edges)
    weights[c.e] = w
    return X, {"gnc_outer": outer, "rejected": int(np.count_nonzero(robust & (w < 0.5))),
               "weights": weights}

"""A third-party rbench plugin, written only against rbench's public interface: what a
library author ships to add a back-end and a method without touching rbench.

* the back-end ``toy`` (entry point ``rbench.adapters: toy``): a small Levenberg-Marquardt
  on SciPy's sparse LU, Jacobians by central differences, the gauge vertex held.  Its capability table: plain least squares (``l2``) natively, and every
  strategy with an rbench outer loop (GNC, adaptive Barron, plugin strategies) around its
  solve with fixed per-edge weights;
* the method ``toy-irls`` (a plugin strategy, Cauchy-weighted by default): iteratively
  reweighted least squares as an outer loop -- weights from the residuals at the current
  estimate, one inner solve, until the weights settle -- which runs on every back-end
  with an inner solve (``numpy``, ``g2o``, ``ceres``, ``gtsam`` and ``toy``).

``tests/test_plugin.py`` puts this folder (with its ``.dist-info``) on the path and runs
both through ``rbench run``, a sweep and the adapter contract.
"""
from __future__ import annotations

import time

import numpy as np
import scipy
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from rbench.errors import ConfigError
from rbench.numerics import lie
from rbench.robust.gnc import Inner, Result
from rbench.robust.mapping import LibraryKernel
from rbench.robust.status import Status
from rbench.solve.backend import Backend, BaseProblem
from rbench.solve.interface import (NATIVE, OUTER_LOOP, Availability, Capabilities,
                                    SolveResult, Support)

#: toy-irls: stop when no weight moves more than this between rounds
WEIGHT_TOL = 1e-4
ROUNDS = 50


def _kernel(k) -> LibraryKernel:
    """The toy runs plain least squares only; robust kernels come through outer loops."""
    if k.name == "l2":
        return LibraryKernel("toy", "l2", "native", "lm", (), "", "the toy's own LM")
    return LibraryKernel("toy", k.name, "unsupported",
                         note="the toy back-end has no robust loss; use toy-irls or gnc-*")


class ToyAdapter(Backend):
    """``--adapter toy``; also offers the strategy ``toy-irls``."""

    name = "toy"
    #: strategies this plugin adds: name -> the canonical kernel it weighs edges with
    strategies = {"toy-irls": "cauchy"}

    def available(self) -> Availability:
        return Availability(True, "", {"scipy": scipy.__version__})

    def capabilities(self) -> Capabilities:
        return Capabilities(strategies={"irls": Support(NATIVE),
                                        **{s: Support(OUTER_LOOP) for s in
                                           ("gnc", "adaptive-barron", "gnc-barron", "*")}},
                            kernel=_kernel, residuals=("log",),
                            options={"residual": "log", "step_tol": 1e-9})

    def problem(self, job) -> "ToyProblem":
        return ToyProblem(job)

    @staticmethod
    def run_strategy(job, problem) -> Result:
        """``toy-irls``: w = kernel weight at the current residuals, an inner solve, again."""
        x, w = job.x0, np.ones(job.graph.n_edges)
        log, its, status, msg = [], 0, Status.MAX_ITERATIONS, f"{ROUNDS} rounds"
        for k in range(1, ROUNDS + 1):
            new = np.ones_like(w)
            new[job.robust] = job.kernel.weight(np.sqrt(problem.x2(x)[job.robust]))
            settled = k > 1 and float(np.max(np.abs(new - w), initial=0.0)) < WEIGHT_TOL
            w = new
            if settled:
                status, msg = Status.CONVERGED, "weights settled"
                break
            inner = problem.inner(x, w, None)
            x, its = inner.poses, its + inner.iterations
            log.extend(inner.log)
            if inner.status in (Status.FAILED, Status.DIVERGED, Status.TIMEOUT):
                status, msg = inner.status, inner.message
                break
        cost = 0.5 * float(np.sum(w * problem.x2(x)))
        return Result(x, status, its, cost, w, msg, log, k, None)


class ToyProblem(BaseProblem):
    """The job's graph for the toy's Levenberg-Marquardt: whitened residuals ``L^T r``
    (``Omega = L L^T``) of ``r = Log(Z^-1 Xi^-1 Xj)``, so the cost is rbench's ``1/2 sum w
    x^2``; Jacobians by central differences on each edge's two poses (right
    perturbations, vectorized over the edges), normal equations by SciPy's SuperLU."""

    def __init__(self, job):
        g = job.graph
        if np.any(g.edge_i == g.edge_j):
            raise ConfigError("the toy back-end has no prior edges")
        self.job, self.g, self.dim = job, g, g.dim
        self.d = lie.tangent_size(g.dim)
        self.L = np.linalg.cholesky(g.information)
        fixed = g.fixed if g.fixed.size else np.array([0])
        self.col = np.full(g.n_poses, -1)
        free = np.setdiff1d(np.arange(g.n_poses), fixed)
        self.col[free] = np.arange(free.size)
        self.n = free.size * self.d
        self.extra = {"residual": "log", "minimizer": "toy LM (central-difference Jacobians)"}
        self._time = 0.0

    @property
    def solver_time_s(self) -> float:
        return self._time

    def x2(self, poses):
        return self.g.mahalanobis_sq(poses)

    def _f(self, X, sw):
        """Whitened, weighted residuals ``(m, d)``."""
        return sw * np.einsum("eji,ej->ei", self.L, self.g.residuals(X))

    def _jacobian(self, X, sw) -> sp.csr_matrix:
        g, d, eps = self.g, self.d, 1e-6
        Xi, Xj, Z = X[g.edge_i], X[g.edge_j], g.measurements

        def r(a, b):
            return lie.log(self.dim, lie.between(self.dim, Z, lie.between(self.dim, a, b)))

        blocks = []
        for side in (0, 1):
            J = np.empty((g.n_edges, d, d))
            for k in range(d):
                e = np.zeros((g.n_edges, d))
                e[:, k] = eps
                plus, minus = lie.exp(self.dim, e), lie.exp(self.dim, -e)
                if side == 0:
                    diff = r(lie.compose(self.dim, Xi, plus), Xj) - \
                        r(lie.compose(self.dim, Xi, minus), Xj)
                else:
                    diff = r(Xi, lie.compose(self.dim, Xj, plus)) - \
                        r(Xi, lie.compose(self.dim, Xj, minus))
                if self.dim == 2:
                    diff[:, 2] = lie.wrap_angle(diff[:, 2])
                J[:, :, k] = diff / (2 * eps)
            blocks.append(sw[:, :, None] * np.einsum("eji,ejk->eik", self.L, J))
        rows, cols, vals = [], [], []
        for v, J in zip((g.edge_i, g.edge_j), blocks):
            keep = self.col[v] >= 0
            e = np.flatnonzero(keep)
            rr = e[:, None, None] * d + np.arange(d)[None, :, None]
            cc = self.col[v][keep][:, None, None] * d + np.arange(d)[None, None, :]
            rows.append(np.broadcast_to(rr, (e.size, d, d)).ravel())
            cols.append(np.broadcast_to(cc, (e.size, d, d)).ravel())
            vals.append(J[keep].ravel())
        return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows),
                                                      np.concatenate(cols))),
                             shape=(g.n_edges * d, self.n))

    def _retract(self, X, dx):
        delta = np.zeros((X.shape[0], self.d))
        free = self.col >= 0
        delta[free] = dx.reshape(-1, self.d)
        return lie.compose(self.dim, X, lie.exp(self.dim, delta))

    def inner(self, x_from, w, cap):
        """LM with the weights ``w`` held fixed (Marquardt's damping, x10 / /10)."""
        j, t = self.job, time.perf_counter()
        try:
            return self._lm(np.array(x_from, float), np.sqrt(np.asarray(w, float))[:, None],
                            cap or j.options.max_iterations)
        finally:
            self._time += time.perf_counter() - t

    def _lm(self, X, sw, cap):
        j = self.job
        f = self._f(X, sw)
        cost = 0.5 * float(np.sum(f * f))
        if not np.isfinite(cost):
            return Inner(X, Status.DIVERGED, 0, "the initial cost is not finite")
        lam, it = 1e-6, 0
        for it in range(1, cap + 1):
            if j.deadline is not None and time.perf_counter() > j.deadline:
                return Inner(X, Status.TIMEOUT, it - 1, "time limit reached")
            J = self._jacobian(X, sw)
            H = (J.T @ J).tocsc()
            grad = J.T @ f.ravel()
            diag = np.maximum(H.diagonal(), 1e-12)
            while True:
                dx = spla.spsolve(H + sp.diags(lam * diag, format="csc"), -grad)
                X_new = self._retract(X, dx)
                f_new = self._f(X_new, sw)
                cost_new = 0.5 * float(np.sum(f_new * f_new))
                if np.isfinite(cost_new) and cost_new < cost:
                    lam = max(lam / 10, 1e-12)
                    break
                lam *= 10
                if lam > 1e10:
                    return Inner(X, Status.CONVERGED, it - 1, "no step decreases the cost")
            decrease = cost - cost_new
            X, f, cost = X_new, f_new, cost_new
            if decrease <= j.options.rel_cost_tol * cost or \
                    float(np.max(np.abs(dx), initial=0.0)) < j.options.step_tol:
                return Inner(X, Status.CONVERGED, it, "relative cost decrease below tolerance")
        return Inner(X, Status.MAX_ITERATIONS, it, f"reached {cap} iterations")

    def native(self) -> SolveResult:
        """Plain least squares (the only kernel the toy runs itself)."""
        inner = self.inner(self.job.x0, np.ones(self.g.n_edges), None)
        cost = 0.5 * float(np.sum(self.x2(inner.poses)))
        return SolveResult(poses=inner.poses, status=inner.status, iterations=inner.iterations,
                           solver_time_s=self._time, cost=cost,
                           weights=np.ones(self.g.n_edges), message=inner.message)

"""Gauss-Newton / Levenberg-Marquardt on the manifold with per-edge robust weights.

One loop serves plain least squares, IRLS with a robust kernel (weights recomputed at every
linearization from the current residuals) and the inner solves of GNC (weights held fixed).
The caller supplies ``weigh(x2) -> (cost_terms, w)``: the per-edge cost in GTSAM's 1/2
convention and the IRLS weight, both functions of the squared whitened residual
``x2 = r^T Omega r``.  Switchable constraints add one variable per robustified edge
(``switches``, :mod:`.switchable`), eliminated from every linear system by a Schur
complement and back-substituted after it.

Levenberg-Marquardt: Marquardt's scaled damping ``H + lambda diag(H)`` with Nielsen's
update of lambda from the gain ratio (Madsen, Nielsen, Tingleff, "Methods for non-linear
least squares problems", 2004, sec. 3.2).  Steps are accepted when the robust cost
decreases.  Stopping: relative cost decrease of an accepted step below ``rel_cost_tol``
(relative to ``tolerance_cost`` where the caller gives one: max-mixture),
step infinity norm below ``step_tol``, the iteration cap, the deadline, or a non-finite
cost.  (GTSAM's LM, step for step, is :mod:`.gtsam_lm`: the inner solve of the ``gtsam``
GNC schedule.)
"""
from __future__ import annotations

import dataclasses
import time
from typing import Callable

import numpy as np

from rbench.numerics import lie
from rbench.solve.interface import IterationRecord, OnStep, SolveOptions, Status
from rbench.graph.io.parametrization import from_tangent
from rbench.numerics.linsolve import NotPositiveDefinite, SPDSolver

from . import g2o_residual, linearize
from .linearize import retract
from .normal_equations import Pattern, assemble, build_pattern, free_index
from .switchable import Switches

LM_MIN_DECREASE = 0.1   # smallest factor applied to lambda after a good step (Nielsen: 1/3)
LM_INITIAL_DAMPING = 1e-6   # relative to diag(H); chosen by measurement (BENCHMARKS.md)

Weigh = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]

#: residual convention -> module with ``relative_and_residuals`` and ``jacobians``
CONVENTIONS = {"log": linearize, "g2o": g2o_residual}
#: the engine's own step test: stop when the step's infinity norm is below this (m, rad)
STEP_TOL = 1e-9


@dataclasses.dataclass
class Problem:
    """A pose graph prepared for solving (arrays only).

    ``residual`` picks the residual convention (:data:`CONVENTIONS`); ``information`` is on
    that residual, so ``x2``, costs and robust weights are all in that convention: for
    ``"g2o"`` it is g2o's error with the file-convention information ``Omega_g2o``
    (:mod:`.g2o_residual`), i.e. exactly g2o's objective."""

    dim: int
    edge_i: np.ndarray
    edge_j: np.ndarray
    measurements: np.ndarray
    information: np.ndarray
    var: np.ndarray                     # free-variable index per vertex, -1 if fixed
    linear: SPDSolver
    patterns: dict = dataclasses.field(default_factory=dict)
    residual: str = "log"

    @classmethod
    def from_graph(cls, graph, linear_solver: str = "auto", residual: str = "log") -> "Problem":
        if residual not in CONVENTIONS:
            raise ValueError(f"unknown residual convention {residual!r}")
        fixed = graph.fixed if graph.fixed.size else np.array([0])
        info = graph.information if residual == "log" else \
            from_tangent(graph.information, graph.dim, "g2o")
        return cls(graph.dim, graph.edge_i, graph.edge_j, graph.measurements, info,
                   free_index(graph.n_poses, fixed), SPDSolver(linear_solver),
                   residual=residual)

    @property
    def d(self) -> int:
        return lie.tangent_size(self.dim)

    def evaluate(self, poses: np.ndarray):
        """``(x2, T, r)``: squared whitened residuals, relative poses, residuals."""
        T, r = CONVENTIONS[self.residual].relative_and_residuals(
            self.dim, poses, self.edge_i, self.edge_j, self.measurements)
        return np.einsum("ei,eij,ej->e", r, self.information, r), T, r

    def jacobians(self, T: np.ndarray, r: np.ndarray):
        """``J_i, J_j`` of this problem's residual from :meth:`evaluate`'s ``T, r``."""
        return CONVENTIONS[self.residual].jacobians(self.dim, T, r)

    def x2(self, poses: np.ndarray) -> np.ndarray:
        return self.evaluate(poses)[0]

    def pattern(self, active: np.ndarray) -> Pattern:
        """Pattern for the active edge set (cached; re-built when the set changes)."""
        key = np.packbits(active).tobytes()
        p = self.patterns.get(key)
        if p is None:
            if len(self.patterns) > 8:
                self.patterns.clear()
            p = self.patterns[key] = build_pattern(self.var, self.edge_i, self.edge_j,
                                                   np.flatnonzero(active), self.d)
        return p


@dataclasses.dataclass
class LoopResult:
    poses: np.ndarray
    status: Status
    iterations: int
    cost: float
    weights: np.ndarray
    message: str
    log: list
    damping: float
    switches: np.ndarray | None = None      # final switch values (switchable constraints)


def _active_terms(p: Pattern, w, r, Ji, Jj, information):
    """``r, Ji, Jj, W`` of the pattern's edges, ``W = w Omega``: the arrays themselves when
    the pattern holds every edge (no gather copies), ``Omega`` itself when every weight
    is 1 (L2: ``1 * Omega`` is ``Omega`` bit for bit)."""
    if p.edges.size == w.size:          # p.edges is 0..m-1 in order (np.flatnonzero)
        W = information if np.all(w == 1.0) else w[:, None, None] * information
        return r, Ji, Jj, W
    a = p.edges
    return r[a], Ji[a], Jj[a], w[a, None, None] * information[a]


def account(opts: SolveOptions) -> dict:
    """What :func:`least_squares` reads of ``opts``: its part of the engine's account
    (:func:`rbench.solve.interface.solver_account`)."""
    return {"algorithm": opts.algorithm, "max_iterations": opts.max_iterations,
            "rel_cost_tol": opts.rel_cost_tol,
            "step_tol": STEP_TOL if opts.step_tol is None else opts.step_tol}


def least_squares(prob: Problem, poses0: np.ndarray, weigh: Weigh, opts: SolveOptions, *,
                  max_iterations: int | None = None, deadline: float | None = None,
                  t0: float | None = None, damping: float | None = None,
                  it_offset: int = 0, switches: Switches | None = None,
                  tolerance_cost: Callable[[np.ndarray, np.ndarray], float] | None = None,
                  on_step: OnStep | None = None) -> LoopResult:
    """Minimize ``sum cost_terms`` from ``poses0`` (see module doc).  With ``switches``
    the cost is theirs (``weigh`` is not used) and the switches are solved for too.
    ``tolerance_cost(x2, w)``, if given, is the cost the relative-decrease test compares
    the decrease with (default: the cost itself; max-mixture's is its cost without the
    components' constants, :func:`rbench.robust.switchable.mm_tolerance_cost`).
    ``on_step(iteration, cost, lambda)``, if given, is told after each iteration
    (:data:`~rbench.solve.interface.OnStep`; the numbers the log records anyway)."""
    t0 = time.perf_counter() if t0 is None else t0
    if opts.step_tol is None:           # unset: the engine's own (what the driver resolves)
        opts = dataclasses.replace(opts, step_tol=STEP_TOL)
    max_it = opts.max_iterations if max_iterations is None else max_iterations
    lm = opts.algorithm == "lm"
    X = np.array(poses0, dtype=float)
    S = None if switches is None else switches.initial
    terms_of = (lambda x2, s: weigh(x2)) if switches is None else switches.weigh
    x2, T, r = prob.evaluate(X)
    terms, w = terms_of(x2, S)
    cost = float(terms.sum())
    lam, nu = ((LM_INITIAL_DAMPING if damping is None else damping) if lm else 0.0), 2.0
    log: list[IterationRecord] = []
    status, message = Status.MAX_ITERATIONS, f"reached {max_it} iterations"
    if not np.isfinite(cost):
        return LoopResult(X, Status.DIVERGED, 0, cost, w, "initial cost is not finite", log, lam)
    it = 0
    for it in range(1, max_it + 1):
        Ji, Jj = prob.jacobians(T, r)
        active = w > 0.0
        p = prob.pattern(active)
        H, g = assemble(p, *_active_terms(p, w, r, Ji, Jj, prob.information))
        h_diag = H.data[p.diag_slots].copy()
        # a free vertex that no active edge touches (all its edges weighted 0) stays put
        h_diag[h_diag == 0.0] = 1.0
        H.data[p.diag_slots] = h_diag
        diag = np.maximum(h_diag, 1e-12 * float(h_diag.max(initial=1.0)))
        if switches is not None:
            lin = switches.linearize(p, r, x2, S, Ji, Jj, prob.information)
            base = H.data.copy()
        accepted, step = False, 0.0
        while True:
            rhs = -g
            if switches is not None:       # Schur complement of the (damped) switch block
                scale = 1.0 / (1.0 + lam) if lm else 1.0
                H.data[:] = base - scale * lin.data1
                rhs = scale * lin.g1 - g
                if lm:
                    H.data[p.diag_slots] += lam * diag
            elif lm:
                H.data[p.diag_slots] = h_diag + lam * diag
            try:
                dx = prob.linear.solve(H, rhs)
            except NotPositiveDefinite as exc:
                if lm and lam < 1e12:
                    lam, nu = lam * nu, nu * 2.0
                    continue
                status, message = Status.FAILED, f"normal equations not positive definite: {exc}"
                break
            delta = np.zeros((X.shape[0], prob.d))
            free = prob.var >= 0
            delta[free] = dx.reshape(-1, prob.d)
            X_new = retract(prob.dim, X, delta)
            S_new = None
            if switches is not None:
                ds = switches.back_substitute(lin, delta, Ji, Jj, scale)
                S_new = switches.clip(S + ds)
            x2_new, T_new, r_new = prob.evaluate(X_new)
            terms_new, w_new = terms_of(x2_new, S_new)
            cost_new = float(terms_new.sum())
            step = float(np.max(np.abs(dx))) if dx.size else 0.0
            if switches is not None and ds.size:
                step = max(step, float(np.max(np.abs(ds))))
            if not lm:
                accepted = np.isfinite(cost_new)
                break
            # elementwise, not a BLAS dot: numpy's threaded BLAS would spin beside CHOLMOD's
            pred = 0.5 * float(np.sum(dx * (lam * diag * dx - g)))
            if switches is not None:
                pred += 0.5 * float(np.sum(ds * (lam * lin.h * ds - lin.gs)))
            gain = (cost - cost_new) / pred if pred > 0 else -1.0
            if np.isfinite(cost_new) and cost_new < cost and gain > 0:
                lam *= max(LM_MIN_DECREASE, 1.0 - (2.0 * gain - 1.0) ** 3)
                nu = 2.0
                accepted = True
                break
            lam, nu = lam * nu, nu * 2.0
            if lam > 1e16 or step < opts.step_tol:
                break
        if status is Status.FAILED:
            break
        now = time.perf_counter() - t0
        decrease = cost - cost_new if accepted else 0.0
        if not lm and not accepted:
            status, message = Status.DIVERGED, "Gauss-Newton step gave a non-finite cost"
        if not lm and accepted and decrease < 0:
            # Gauss-Newton overshot: keep the better estimate; an increase at rounding
            # level means the optimum is reached
            accepted = False
            if -decrease <= 1e-10 * max(cost, 1e-300):
                status, message = Status.CONVERGED, "Gauss-Newton step no longer decreases the cost"
            else:
                status, message = Status.DIVERGED, "Gauss-Newton step increased the cost"
        if accepted:
            X, x2, T, r, w, cost, S = X_new, x2_new, T_new, r_new, w_new, cost_new, S_new
        log.append(IterationRecord(it_offset + it, cost, step if accepted else 0.0, lam,
                                   int(np.count_nonzero(w > 0)), float(w.min(initial=1.0)),
                                   float(w.mean()) if w.size else 1.0, now))
        if on_step is not None:
            on_step(it, cost, lam)
        if not np.isfinite(cost):
            status, message = Status.DIVERGED, "cost is not finite"
            break
        if not accepted:
            if lm:
                status, message = Status.CONVERGED, "no step decreases the cost (LM damping maxed)"
            break
        ref = cost if tolerance_cost is None else tolerance_cost(x2, w)
        if cost == 0.0 or abs(decrease) <= opts.rel_cost_tol * ref:
            status, message = Status.CONVERGED, "relative cost decrease below tolerance"
            break
        if step < opts.step_tol:
            status, message = Status.CONVERGED, "step below tolerance"
            break
        if deadline is not None and time.perf_counter() > deadline:
            status, message = Status.TIMEOUT, "time limit reached"
            break
    if switches is not None:
        return LoopResult(X, status, it, cost, switches.weights(S, w.size), message, log, lam, S)
    return LoopResult(X, status, it, cost, w, message, log, lam)

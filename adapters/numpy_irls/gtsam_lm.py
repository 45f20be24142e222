"""GTSAM's Levenberg-Marquardt, step for step: the inner solve of the ``gtsam`` GNC schedule.

The engine's own LM (:mod:`.solver`) damps Marquardt-style, ``H + lambda diag(H)``, and
updates lambda from the gain ratio (Nielsen).  ``GncLMOptimizer`` runs GTSAM's
``LevenbergMarquardtOptimizer`` with the parameters the GTSAM adapter passes
(``rbench.robust.mapping.GTSAM_LM``: GTSAM's defaults, with the stopping tolerances set from
:class:`~rbench.solve.interface.SolveOptions`).  Differences in damping move the iterates, and in
GNC's non-convex inner problems a different path can end in a different minimum, so this
module reproduces GTSAM 4.3's ``LevenbergMarquardtOptimizer::iterate`` / ``tryLambda``
and ``NonlinearOptimizer::defaultOptimize`` / ``checkConvergence``:

* damping ``H + lambda I`` (``diagonalDamping`` false: a prior of information ``lambda``
  on every variable), lambda starting at ``lambdaInitial`` on every call;
* a trial step is judged by ``modelFidelity = costChange / linearizedCostChange``, with
  ``linearizedCostChange = -(g.dx + dx.H.dx/2)`` of the undamped system; it is accepted
  when the linear decrease exceeds ``eps`` times the linearized error and the fidelity
  exceeds ``minModelFidelity``; then ``lambda /= lambdaFactor`` (floored at
  ``lambdaLowerBound``), otherwise ``lambda *= lambdaFactor`` until ``lambdaUpperBound``
  ("giving up": the iterate is unchanged);
* a trial whose ``|costChange|`` is below ``relativeErrorTol * error`` ends the lambda
  search (accepted if it was a good step);
* after each iteration, GTSAM's ``checkConvergence(relativeErrorTol, absoluteErrorTol,
  errorTol, before, after)``; the iteration cap counts accepted steps only.

Cost ``sum cost_terms`` in GTSAM's 1/2 convention (the caller's ``weigh``, as in
:func:`.solver.least_squares`).  The gauge is the engine's fixed vertex where GTSAM has a
``PriorFactor`` of sigma 1e-8: its error stays ~1e-20, below every tolerance.
"""
from __future__ import annotations

import time

import numpy as np

from rbench.solve.interface import IterationRecord, OnStep, SolveOptions, Status
from rbench.numerics.linsolve import NotPositiveDefinite
from rbench.robust.mapping import GTSAM_LM

from .linearize import retract
from .normal_equations import assemble
from .solver import LoopResult, Problem, Weigh

EPS = float(np.finfo(float).eps)


def check_convergence(before: float, after: float, rel_tol: float) -> bool:
    """GTSAM's ``checkConvergence`` (NonlinearOptimizer.cpp) with the adapter's
    ``absoluteErrorTol`` and ``errorTol``."""
    if after <= GTSAM_LM.error_tol:
        return True
    decrease = before - after
    return bool((rel_tol and decrease / before <= rel_tol)
                or decrease <= GTSAM_LM.absolute_error_tol)


def account(opts: SolveOptions) -> dict:
    """What :func:`least_squares` reads of ``opts`` (GTSAM's LM: no step test, always LM;
    :func:`.solver.account`)."""
    return {"algorithm": "lm", "max_iterations": opts.max_iterations,
            "rel_cost_tol": opts.rel_cost_tol, "step_tol": None}


def least_squares(prob: Problem, poses0: np.ndarray, weigh: Weigh, opts: SolveOptions, *,
                  max_iterations: int | None = None, deadline: float | None = None,
                  t0: float | None = None, on_step: OnStep | None = None) -> LoopResult:
    """Minimize ``sum cost_terms`` from ``poses0`` as GTSAM's LM does (module doc);
    ``on_step`` as in :func:`.solver.least_squares`."""
    t0 = time.perf_counter() if t0 is None else t0
    max_it = opts.max_iterations if max_iterations is None else max_iterations
    rel_tol = opts.rel_cost_tol
    p_lm = GTSAM_LM
    X = np.array(poses0, dtype=float)
    x2, T, r = prob.evaluate(X)
    terms, w = weigh(x2)
    cost = float(terms.sum())
    lam = p_lm.lambda_initial
    log: list[IterationRecord] = []
    if not np.isfinite(cost):
        return LoopResult(X, Status.DIVERGED, 0, cost, w, "initial cost is not finite", log, lam)
    if cost <= p_lm.error_tol:
        return LoopResult(X, Status.CONVERGED, 0, cost, w, "initial cost below errorTol", log,
                          lam)
    accepted_steps = 0
    status, message = Status.MAX_ITERATIONS, f"reached {max_it} iterations"
    free = prob.var >= 0
    while accepted_steps < max_it:
        before = cost
        Ji, Jj = prob.jacobians(T, r)
        p = prob.pattern(w > 0.0)
        a = p.edges
        H, g = assemble(p, r[a], Ji[a], Jj[a], w[a, None, None] * prob.information[a])
        h_diag = H.data[p.diag_slots].copy()
        # a free vertex that no active edge touches: GTSAM's lambda I alone keeps it put
        # (g = 0 there), which this unit diagonal does too at every lambda
        h_diag[h_diag == 0.0] = 1.0
        H.data[p.diag_slots] = h_diag
        # GTSAM's linear error at dx = 0 (the linearized cost; for fixed weights the cost)
        lin0 = 0.5 * float(np.sum(w * x2))
        gave_up, step = False, 0.0
        while True:
            H.data[p.diag_slots] = h_diag + lam
            success, stop, fidelity = False, False, 0.0
            try:
                dx = prob.linear.solve(H, -g)
            except NotPositiveDefinite:
                dx = None
            if dx is not None:
                # undamped model decrease: (H + lam I) dx = -g gives -(g.dx + dx.H.dx/2)
                lin_change = 0.5 * float(np.sum(dx * (lam * dx - g)))
                if lin_change >= 0:
                    delta = np.zeros((X.shape[0], prob.d))
                    delta[free] = dx.reshape(-1, prob.d)
                    X_new = retract(prob.dim, X, delta)
                    x2_new, T_new, r_new = prob.evaluate(X_new)
                    terms_new, w_new = weigh(x2_new)
                    cost_new = float(terms_new.sum())
                    change = cost - cost_new
                    if lin_change > EPS * lin0:
                        fidelity = change / lin_change
                        success = fidelity > p_lm.min_model_fidelity
                    stop = abs(change) < rel_tol * cost
            if success:
                step = float(np.max(np.abs(dx))) if dx.size else 0.0
                lam = max(p_lm.lambda_lower_bound, lam / p_lm.lambda_factor)
                X, x2, T, r, w, cost = X_new, x2_new, T_new, r_new, w_new, cost_new
                accepted_steps += 1
                break
            if stop:
                break
            lam *= p_lm.lambda_factor
            if lam >= p_lm.lambda_upper_bound:
                gave_up = True
                break
        log.append(IterationRecord(len(log) + 1, cost, step, lam,
                                   int(np.count_nonzero(w > 0)), float(w.min(initial=1.0)),
                                   float(w.mean()) if w.size else 1.0,
                                   time.perf_counter() - t0))
        if on_step is not None:
            on_step(len(log), cost, lam)
        if not np.isfinite(cost):
            status, message = Status.DIVERGED, "cost is not finite"
            break
        if check_convergence(before, cost, rel_tol):
            status = Status.CONVERGED
            message = ("LM gave up at lambdaUpperBound" if gave_up
                       else "GTSAM's checkConvergence holds")
            break
        if deadline is not None and time.perf_counter() > deadline:
            status, message = Status.TIMEOUT, "time limit reached"
            break
    return LoopResult(X, status, accepted_steps, cost, w, message, log, lam)

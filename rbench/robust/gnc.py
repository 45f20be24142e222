"""Graduated non-convexity (Yang, Antonante, Tzoumas, Carlone, "Graduated Non-Convexity for
Robust Spatial Perception", RA-L 2020): the control-parameter schedule and weights, as pure
functions shared by every adapter that runs GNC as an outer loop (NumPy, g2o, Ceres).

Notation: ``x2`` is the squared whitened residual ``x^2 = r^T Omega r`` of each edge,
``cbar`` the TLS / GM threshold in sigma units (``cbar2 = cbar**2``), ``mu`` the control
parameter.  GTSAM (GncOptimizer, 4.3.0) calls it lambda and states thresholds as a cost
``barcSq = cbar**2 / 2``; with that substitution its formulas are exactly these (checked
against GTSAM's own ``GncLMOptimizer`` by ``tests/test_gnc_exact.py``: same outer
iterations, weights and poses).

* GNC-TLS (paper eq. 14): ``w = 1`` if ``x2 <= mu/(mu+1) cbar2``; ``w = 0`` if
  ``x2 >= (mu+1)/mu cbar2``; otherwise ``w = cbar/x sqrt(mu(mu+1)) - mu``.
  ``mu0 = cbar2 / (2 max x2 - cbar2)``; ``mu <- step * mu``; converged when every weight
  is binary (within ``weights_tol``).
* GNC-GM (paper eq. 12): ``w = (mu cbar2 / (x2 + mu cbar2))^2``; ``mu0 = 2 max x2 / cbar2``;
  ``mu <- max(1, mu / step)``; converged once ``mu == 1`` has been used.

:func:`run` is the outer loop itself (schedules restart / gtsam / warm / fast; ``gtsam`` is
:func:`run_gtsam`, GTSAM's ``GncOptimizer::optimize`` with its own ``mu0`` and stop tests,
``fast`` is :func:`run_fast`);
an adapter supplies only its inner weighted least-squares solve and the residuals.
"""
from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence

import numpy as np

from rbench.robust.status import Status

MU_MIN = 1e-6  # GTSAM's clamp of the initial TLS parameter
GNC_WEIGHTS_TOL = 1e-4  # GTSAM weightsTol: a weight this close to 0 or 1 counts as binary


def initial_mu(loss: str, x2: np.ndarray, cbar2: float, mu_min: float = MU_MIN) -> float | None:
    """``mu0`` from the residuals of the robustified edges; None when TLS has nothing to
    do (every residual already below the threshold: the least-squares solution stands).
    TLS clamps ``mu0`` at ``mu_min`` (GTSAM's :data:`MU_MIN`); at the clamp every edge with
    ``x2 > (1 + 1/mu_min) cbar2`` starts at weight 0."""
    x2 = np.asarray(x2, float)
    if x2.size == 0:
        return None
    if loss == "tls":
        big = x2[x2 > 0.5 * cbar2]
        if big.size == 0:
            return None
        return max(mu_min, float(np.min(cbar2 / (2.0 * big - cbar2))))
    return max(1.0, float(2.0 * np.max(x2) / cbar2))


def start_mu(loss: str, x2: np.ndarray, cbar2: float, mode: str = "all") -> float | None:
    """The first control parameter of the ``restart`` / ``warm`` / ``fast`` loops from the
    robustified edges' residuals ``x2`` at the initial guess (``MethodSpec.gnc_mu0``).

    ``"all"``: :func:`initial_mu` over every edge (Yang et al.): the first surrogate is
    convex on all of them, so the first solves are close to least squares and an initial
    guess's knowledge of which edges fit is not used.  ``"gate"``: the same rule over the
    edges with ``x2 <= cbar2`` at the guess, the ones the guess accepts.  TLS then starts
    at ``mu0 >= 1``: accepted edges at or near weight 1, edges beyond ``(1 + 1/mu0) cbar2``
    at 0, the band between graduated as usual.  With no accepted edge above ``cbar2 / 2``
    the rule has no bound and TLS starts at ``1 / MU_MIN`` (the limit, a hard gate); GM
    starts at ``mu0 <= 2``.  None: nothing is robustified, least squares stands."""
    x2 = np.asarray(x2, float)
    if mode == "all" or x2.size == 0:
        return initial_mu(loss, x2, cbar2)
    mu = initial_mu(loss, x2[x2 <= cbar2], cbar2)
    if mu is None:
        return 1.0 / MU_MIN if loss == "tls" else 1.0
    return mu


def weights(loss: str, x2: np.ndarray, mu: float, cbar2: float) -> np.ndarray:
    """GNC weights of the robustified edges at control parameter ``mu``."""
    x2 = np.asarray(x2, float)
    if loss == "tls":
        lo, hi = mu / (mu + 1.0) * cbar2, (mu + 1.0) / mu * cbar2
        w = np.empty_like(x2)
        inner = x2 <= lo
        outer = x2 >= hi
        mid = ~inner & ~outer
        w[inner], w[outer] = 1.0, 0.0
        w[mid] = np.sqrt(cbar2 * mu * (mu + 1.0) / x2[mid]) - mu
        return np.clip(w, 0.0, 1.0)
    a = mu * cbar2
    return (a / (x2 + a)) ** 2


def update_mu(loss: str, mu: float, step: float) -> float:
    return mu * step if loss == "tls" else max(1.0, mu / step)


def converged(loss: str, w: np.ndarray, mu_used: float,
              weights_tol: float = GNC_WEIGHTS_TOL) -> bool:
    """TLS: all weights binary; GM: the final parameter mu = 1 has been applied."""
    if loss == "tls":
        return bool(np.all((w <= weights_tol) | (w >= 1.0 - weights_tol)))
    return mu_used <= 1.0


# ---------------------------------------------------------------------------------------
# The outer loop, shared by every adapter that runs GNC itself (NumPy, g2o, Ceres)
# ---------------------------------------------------------------------------------------
@dataclasses.dataclass
class Inner:
    """What an adapter's inner weighted least-squares solve returns to :func:`run`.

    ``log`` holds :class:`rbench.robust.status.IterationRecord` numbered from 1 within this
    solve; :func:`run` renumbers them to run on across the inner solves."""

    poses: np.ndarray
    status: Status
    iterations: int
    message: str = ""
    log: Sequence = ()


@dataclasses.dataclass
class Result:
    """Outcome of :func:`run`.  ``cost`` is the final weighted cost in GTSAM's ½
    convention, ``½ Σ w x²``; ``mu`` the last control parameter (None: GNC had nothing to
    do, the least-squares solution stands)."""

    poses: np.ndarray
    status: Status
    iterations: int
    cost: float
    weights: np.ndarray
    message: str
    log: list
    outer_iterations: int
    mu: float | None
    #: the ``gtsam`` schedule's first solve (least squares, every weight 1): its final
    #: cost (½ convention), iterations and status -- where two libraries' runs of the same
    #: GNC part, this says whether their own LMs already parted there
    first_solve: dict | None = None


#: ``solve(x_from, weights, max_iterations)``: the adapter's inner weighted least squares
#: from ``x_from`` with per-edge weights ``weights`` (1 on the non-robustified edges) and
#: an iteration cap (None: the adapter's own ``SolveOptions.max_iterations``, i.e. "to
#: convergence").  The adapter closes over its options, deadline and problem.
Solve = Callable[[np.ndarray, np.ndarray, "int | None"], Inner]
#: ``x2(poses)``: squared whitened residual of every edge (unweighted information).
X2 = Callable[[np.ndarray], np.ndarray]

COST_TOL = 1e-5  # relative change of the weighted cost that ends GNC (GTSAM relativeCostTol)

#: the :class:`~rbench.robust.methods.MethodSpec` fields each schedule's loop reads (beside
#: ``gnc_schedule``): what a result states it ran (:func:`settings`); a field a schedule
#: does not read is refused when given (:func:`rbench.solve.driver.refusal`).  ``gtsam``
#: computes its own first control parameter and runs every inner solve to convergence.
SCHEDULE_FIELDS = {"gtsam": ("gnc_step", "gnc_max_outer"),
                   "restart": ("gnc_step", "gnc_max_outer", "gnc_inner_iterations", "gnc_mu0"),
                   "warm": ("gnc_step", "gnc_max_outer", "gnc_inner_iterations", "gnc_mu0"),
                   "fast": ("gnc_step", "gnc_max_outer", "gnc_inner_tol", "gnc_mu0")}


def settings(method) -> dict:
    """The loop's account of what it runs for ``method``: its schedule and the fields that
    schedule reads (:data:`SCHEDULE_FIELDS`), as a result's ``extra`` records them."""
    return {"gnc_schedule": method.gnc_schedule,
            **{f: getattr(method, f) for f in SCHEDULE_FIELDS[method.gnc_schedule]}}


def _renumber(log: Sequence, offset: int) -> list:
    if not offset:
        return list(log)
    return [dataclasses.replace(r, iteration=r.iteration + offset) for r in log]


def run(loss: str, cbar2: float, robust: np.ndarray, x0: np.ndarray, solve: Solve, x2: X2,
        method) -> Result:
    """GNC outer loop (Yang et al. 2020, Algorithm 1) around an adapter's inner solver.

    ``mu0`` comes from the residuals at the initial values, as GTSAM computes it
    (:func:`start_mu`: over every robustified edge, or over those inside the threshold with
    ``method.gnc_mu0 = "gate"``); the
    non-robustified edges (``~robust``) are the known inliers, weight 1.  Schedules
    (``method.gnc_schedule``, measurements behind the default in
    :class:`rbench.robust.methods.MethodSpec`):

    ``restart`` (default)
        each outer iteration runs ``method.gnc_inner_iterations`` iterations from the
        initial values under the new weights; once the weights have converged, one full
        solve from the last estimate polishes it.
    ``gtsam``
        ``GncLMOptimizer``'s loop, line for line (:func:`run_gtsam`); the adapter should
        give it GTSAM's LM as the inner solve (the NumPy engine does).
    ``warm``
        the inner iterations continue from the previous estimate instead (GNC-GM then
        follows the outlier-ruined early estimates into a minimum 10-100x worse in ATE).
    ``fast``
        safeguarded warm starts and an adaptive inner-iteration count (:func:`run_fast`).

    ``restart`` and ``warm`` stop when the weights have converged (:func:`converged`), the
    weighted cost changes by less than :data:`COST_TOL` relative, ``method.gnc_max_outer``
    is reached, or an inner solve fails, diverges or times out (its status is returned).
    The adapter's inner solver should start each inner solve with fresh LM damping
    (measured with the NumPy engine: a carried-over lambda, or plain GN, lets the estimate
    lag the weights and loses inliers).
    """
    if method.gnc_schedule == "gtsam":
        return run_gtsam(loss, cbar2, robust, x0, solve, x2, method)
    if method.gnc_schedule == "fast":
        return run_fast(loss, cbar2, robust, x0, solve, x2, method)
    robust = np.asarray(robust, bool)
    start = np.asarray(x0, float)
    ones = np.ones(robust.shape[0])
    schedule = method.gnc_schedule
    inner = _Counter(solve)
    mu = start_mu(loss, x2(start)[robust], cbar2, method.gnc_mu0)
    if mu is None:                     # every residual already inside the threshold
        return _least_squares(inner, x2, start, ones)
    X = start
    w = ones.copy()
    prev_cost = np.inf
    outer = 0
    status, message = Status.MAX_ITERATIONS, f"reached {method.gnc_max_outer} GNC iterations"
    for outer in range(1, method.gnc_max_outer + 1):
        w = ones.copy()
        w[robust] = weights(loss, x2(X)[robust], mu, cbar2)
        res = inner(X if schedule == "warm" else start, w, method.gnc_inner_iterations)
        X = res.poses
        if res.status in _STOPS:
            status, message = res.status, f"GNC inner solve: {res.message}"
            break
        cost = float(np.sum(w * x2(X)))
        if converged(loss, w[robust], mu):
            status, message = Status.CONVERGED, "GNC weights converged"
            break
        if np.isfinite(prev_cost) and abs(prev_cost - cost) <= COST_TOL * max(cost, 1e-300):
            status, message = Status.CONVERGED, "GNC weighted cost converged"
            break
        prev_cost = cost
        mu = update_mu(loss, mu, method.gnc_step)
    return _polished(inner, x2, X, w, status, message, outer, mu)


def _least_squares(inner, x2: X2, start, ones) -> Result:
    """GNC with nothing to do (every residual already inside the threshold): the
    least-squares solution stands, weights 1, no outer iteration."""
    base = inner(start, ones, None)
    return Result(base.poses, base.status, inner.iterations, float(0.5 * np.sum(x2(base.poses))),
                  ones, base.message, inner.log, 0, None)


def _polished(inner, x2: X2, X, w, status: Status, message: str, outer: int, mu) -> Result:
    """The end of the ``restart`` / ``warm`` / ``fast`` loops: once the weights have
    converged, one full solve under the final weights from the last estimate."""
    if status is Status.CONVERGED:
        res = inner(X, w, None)
        X = res.poses
        if res.status is Status.TIMEOUT:
            status, message = res.status, "time limit reached in the final solve"
    return Result(X, status, inner.iterations, float(0.5 * np.sum(w * x2(X))), w, message,
                  inner.log, outer, mu)


def gtsam_initial_mu(loss: str, x2: np.ndarray, cbar2: float) -> float:
    """``GncOptimizer::initializeMu`` over *every* edge (known inliers too, as GTSAM loops
    over all factors): TLS ``min cbar2 / (2 x2 - cbar2)`` over ``x2 > cbar2/2``, clamped
    up to :data:`MU_MIN`, and -1 when no edge qualifies; GM ``max 2 x2 / cbar2``, not
    clamped (GTSAM does not clamp it to 1)."""
    x2 = np.asarray(x2, float)
    if loss == "tls":
        big = x2[2.0 * x2 - cbar2 > 0]
        return max(MU_MIN, float(np.min(cbar2 / (2.0 * big - cbar2)))) if big.size else -1.0
    return float(np.max(2.0 * x2 / cbar2, initial=0.0))


def run_gtsam(loss: str, cbar2: float, robust: np.ndarray, x0: np.ndarray, solve: Solve,
              x2: X2, method) -> Result:
    """``GncOptimizer::optimize`` (GTSAM 4.3.0, linear scheduler) with ``solve`` as its
    base optimizer; costs in GTSAM's 1/2 convention, ``mu`` is GTSAM's lambda.

    A least-squares solve from ``x0``; ``mu0`` = :func:`gtsam_initial_mu` of the
    residuals at ``x0``; ``prev_cost`` = the least-squares cost.  Nothing more when
    ``mu0 <= 0`` or no edge is robustified.  Then per outer iteration: the weights from
    the last result, a full inner solve from ``x0``, ``cost = 1/2 sum w x2`` at its
    result, and the stop test in GTSAM's order: relative cost change
    ``|cost - prev_cost| / max(prev_cost, 1e-7) < COST_TOL``, then all weights within
    ``GNC_WEIGHTS_TOL`` of 0 or 1 (TLS), then ``|mu - 1| < 1e-9`` (GM); otherwise ``mu`` is
    updated and ``prev_cost = cost``.  An inner solve that fails, diverges or times out
    ends the loop with its status (GTSAM would carry on; rbench reports it)."""
    robust = np.asarray(robust, bool)
    start = np.asarray(x0, float)
    w = np.ones(robust.shape[0])
    inner = _Counter(solve)
    base = inner(start, w, None)
    X = base.poses
    mu = gtsam_initial_mu(loss, x2(start), cbar2)
    prev_cost = float(0.5 * np.sum(x2(X)))
    first = {"cost": prev_cost, "iterations": int(base.iterations),
             "status": base.status.value}
    if base.status in _STOPS or mu <= 0 or not robust.any():
        return Result(X, base.status, inner.iterations, prev_cost, w, base.message,
                      inner.log, 0, None, first)
    status, message = Status.MAX_ITERATIONS, f"reached {method.gnc_max_outer} GNC iterations"
    outer = 0
    for outer in range(1, method.gnc_max_outer + 1):
        w = np.ones(robust.shape[0])
        w[robust] = weights(loss, x2(X)[robust], mu, cbar2)
        res = inner(start, w, None)
        X = res.poses
        if res.status in _STOPS:
            status, message = res.status, f"GNC inner solve: {res.message}"
            break
        cost = float(0.5 * np.sum(w * x2(X)))
        if abs(cost - prev_cost) / max(prev_cost, 1e-7) < COST_TOL:
            status, message = Status.CONVERGED, "GNC weighted cost converged"
            break
        if loss == "tls" and converged(loss, w, mu):
            status, message = Status.CONVERGED, "GNC weights converged"
            break
        if loss != "tls" and abs(mu - 1.0) < 1e-9:
            status, message = Status.CONVERGED, "GNC control parameter reached 1"
            break
        mu = update_mu(loss, mu, method.gnc_step)
        prev_cost = cost
    return Result(X, status, inner.iterations, float(0.5 * np.sum(w * x2(X))), w, message,
                  inner.log, outer, mu, first)


def run_fast(loss: str, cbar2: float, robust: np.ndarray, x0: np.ndarray, solve: Solve,
             x2: X2, method) -> Result:
    """The ``fast`` schedule: GNC's continuation with safeguarded warm starts and an
    adaptive inner-iteration count.

    ``mu0`` and the first weights come from the residuals at ``x0`` (no least-squares
    solve first, as ``restart``); the weights of the first outer iteration never end GNC
    (from a poor ``x0`` they can all be binary at once, measured on a small 3D sphere).
    Each outer iteration starts from whichever of the
    previous estimate and ``x0`` has the lower weighted cost under the new weights (the
    previous estimate is the continuation start; ``x0`` guards against an estimate that
    outliers have bent) and takes one-iteration inner solves until one lowers the
    weighted cost by less than ``method.gnc_inner_tol`` relative (at most
    :data:`FAST_MAX_INNER`): one step where the weights barely moved, more where they
    did, instead of a fixed count.  TLS stops only when every weight is binary (a
    weighted cost that stops changing while weights are still fractional does not end
    it: that stop accepted an outlier at weight > 1/2 under ``restart``), GM once
    ``mu = 1`` has been used; the final weights get one full solve (from the estimate
    the guard picks) instead of the stepped one.
    ``method.gnc_max_outer`` caps the loop."""
    robust = np.asarray(robust, bool)
    start = np.asarray(x0, float)
    ones = np.ones(robust.shape[0])
    inner = _Counter(solve)
    mu = start_mu(loss, x2(start)[robust], cbar2, method.gnc_mu0)
    if mu is None:                     # every residual already inside the threshold
        return _least_squares(inner, x2, start, ones)
    X, w, outer = start, ones, 0
    x2_start = x2(start)
    status, message = Status.MAX_ITERATIONS, f"reached {method.gnc_max_outer} GNC iterations"
    for outer in range(1, method.gnc_max_outer + 1):
        x2_X = x2(X)
        w = ones.copy()
        w[robust] = weights(loss, x2_X[robust], mu, cbar2)
        cost_X, cost_start = float(np.sum(w * x2_X)), float(np.sum(w * x2_start))
        X, cost = (X, cost_X) if cost_X <= cost_start else (start, cost_start)
        if outer > 1 and converged(loss, w[robust], mu):
            status, message = Status.CONVERGED, "GNC weights converged"
            break
        res = _solve_until(inner, X, cost, w, x2, method.gnc_inner_tol, FAST_MAX_INNER)
        X = res.poses
        if res.status in _STOPS:
            status, message = res.status, f"GNC inner solve: {res.message}"
            break
        mu = update_mu(loss, mu, method.gnc_step)
    return _polished(inner, x2, X, w, status, message, outer, mu)


FAST_MAX_INNER = 20  # cap on the one-iteration inner steps per outer iteration (fast)


def _solve_until(inner, x_from, cost, w, x2, rel_tol, cap):
    """One-iteration inner solves from ``x_from`` (weighted cost ``cost = sum w x2``
    there) until one lowers the weighted cost by less than ``rel_tol`` relative, or
    ``cap`` of them."""
    res = None
    for _ in range(cap):
        res = inner(x_from, w, 1)
        if res.status in _STOPS:
            return res
        x_from = res.poses
        new = float(np.sum(w * x2(x_from)))
        if cost - new <= rel_tol * max(cost, 1e-300):
            break
        cost = new
    return res


_STOPS = (Status.FAILED, Status.DIVERGED, Status.TIMEOUT)


class _Counter:
    """Calls the adapter's inner solve and keeps the running iteration count and the log
    (renumbered to run on across the inner solves)."""

    def __init__(self, solve: Solve):
        self.solve, self.iterations, self.log = solve, 0, []

    def __call__(self, x_from, w, cap) -> Inner:
        res = self.solve(x_from, w, cap)
        self.log += _renumber(res.log, self.iterations)
        self.iterations += res.iterations
        return res

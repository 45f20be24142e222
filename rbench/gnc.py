"""Graduated non-convexity (Yang, Antonante, Tzoumas, Carlone, "Graduated Non-Convexity for
Robust Spatial Perception", RA-L 2020): the control-parameter schedule and weights, as pure
functions shared by every adapter that runs GNC as an outer loop (NumPy, g2o, Ceres).

Notation: ``x2`` is the squared whitened residual ``x^2 = r^T Omega r`` of each edge,
``cbar`` the TLS / GM threshold in sigma units (``cbar2 = cbar**2``), ``mu`` the control
parameter.  GTSAM (GncOptimizer, 4.3.0) calls it lambda and states thresholds as a cost
``barcSq = cbar**2 / 2``; with that substitution its formulas are exactly these (checked in
``../shared/reference/kernel-conventions.md`` section 4).

* GNC-TLS (paper eq. 14): ``w = 1`` if ``x2 <= mu/(mu+1) cbar2``; ``w = 0`` if
  ``x2 >= (mu+1)/mu cbar2``; otherwise ``w = cbar/x sqrt(mu(mu+1)) - mu``.
  ``mu0 = cbar2 / (2 max x2 - cbar2)``; ``mu <- step * mu``; converged when every weight
  is binary (within ``weights_tol``).
* GNC-GM (paper eq. 12): ``w = (mu cbar2 / (x2 + mu cbar2))^2``; ``mu0 = 2 max x2 / cbar2``;
  ``mu <- max(1, mu / step)``; converged once ``mu == 1`` has been used.

:func:`run` is the outer loop itself (schedules restart / gtsam / warm); an adapter supplies
only its inner weighted least-squares solve and the residuals.
"""
from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence

import numpy as np

from .adapter import Status

MU_MIN = 1e-6  # GTSAM's clamp of the initial TLS parameter


def initial_mu(loss: str, x2: np.ndarray, cbar2: float) -> float | None:
    """``mu0`` from the residuals of the robustified edges; None when TLS has nothing to
    do (every residual already below the threshold: the least-squares solution stands)."""
    x2 = np.asarray(x2, float)
    if x2.size == 0:
        return None
    if loss == "tls":
        big = x2[x2 > 0.5 * cbar2]
        if big.size == 0:
            return None
        return max(MU_MIN, float(np.min(cbar2 / (2.0 * big - cbar2))))
    return max(1.0, float(2.0 * np.max(x2) / cbar2))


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


def converged(loss: str, w: np.ndarray, mu_used: float, weights_tol: float = 1e-4) -> bool:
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

    ``log`` holds :class:`rbench.adapter.IterationRecord` numbered from 1 within this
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


#: ``solve(x_from, weights, max_iterations)``: the adapter's inner weighted least squares
#: from ``x_from`` with per-edge weights ``weights`` (1 on the non-robustified edges) and
#: an iteration cap (None: the adapter's own ``SolveOptions.max_iterations``, i.e. "to
#: convergence").  The adapter closes over its options, deadline and problem.
Solve = Callable[[np.ndarray, np.ndarray, "int | None"], Inner]
#: ``x2(poses)``: squared whitened residual of every edge (unweighted information).
X2 = Callable[[np.ndarray], np.ndarray]

COST_TOL = 1e-5  # relative change of the weighted cost that ends GNC (GTSAM relativeCostTol)


def _renumber(log: Sequence, offset: int) -> list:
    if not offset:
        return list(log)
    return [dataclasses.replace(r, iteration=r.iteration + offset) for r in log]


def run(loss: str, cbar2: float, robust: np.ndarray, x0: np.ndarray, solve: Solve, x2: X2,
        method) -> Result:
    """GNC outer loop (Yang et al. 2020, Algorithm 1) around an adapter's inner solver.

    ``mu0`` comes from the residuals at the initial values, as GTSAM computes it; the
    non-robustified edges (``~robust``) are the known inliers, weight 1.  Schedules
    (``method.gnc_schedule``, measurements behind the default in
    :class:`rbench.methods.MethodSpec`):

    ``restart`` (default)
        each outer iteration runs ``method.gnc_inner_iterations`` iterations from the
        initial values under the new weights; once the weights have converged, one full
        solve from the last estimate polishes it.
    ``gtsam``
        GTSAM's schedule: a least-squares solve first, every inner solve run to
        convergence from the initial values (the results of ``GncLMOptimizer``).
    ``warm``
        the inner iterations continue from the previous estimate instead (GNC-GM then
        follows the outlier-ruined early estimates into a minimum 10-100x worse in ATE).

    Stops when the weights have converged (:func:`converged`), the weighted cost changes
    by less than :data:`COST_TOL` relative, ``method.gnc_max_outer`` is reached, or an
    inner solve fails, diverges or times out (its status is returned).  The adapter's
    inner solver should start each inner solve with fresh LM damping (measured with the
    NumPy engine: a carried-over lambda, or plain GN, lets the estimate lag the weights
    and loses inliers).
    """
    robust = np.asarray(robust, bool)
    start = np.asarray(x0, float)
    ones = np.ones(robust.shape[0])
    schedule = method.gnc_schedule
    log: list = []
    iterations = 0

    def inner(x_from, w, cap):
        nonlocal iterations, log
        res = solve(x_from, w, cap)
        log += _renumber(res.log, iterations)
        iterations += res.iterations
        return res

    mu = initial_mu(loss, x2(start)[robust], cbar2)
    if schedule == "gtsam" or mu is None:
        base = inner(start, ones, None)
        if mu is None:                     # every residual already inside the threshold
            return Result(base.poses, base.status, iterations,
                          float(0.5 * np.sum(x2(base.poses))), ones, base.message, log, 0, None)
        X = base.poses
    else:
        X = start
    w = ones.copy()
    prev_cost = np.inf
    outer = 0
    status, message = Status.MAX_ITERATIONS, f"reached {method.gnc_max_outer} GNC iterations"
    for outer in range(1, method.gnc_max_outer + 1):
        w = ones.copy()
        w[robust] = weights(loss, x2(X)[robust], mu, cbar2)
        res = inner(X if schedule == "warm" else start, w,
                    None if schedule == "gtsam" else method.gnc_inner_iterations)
        X = res.poses
        if res.status in (Status.FAILED, Status.DIVERGED, Status.TIMEOUT):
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
    if status is Status.CONVERGED and schedule != "gtsam":
        res = inner(X, w, None)
        X = res.poses
        if res.status is Status.TIMEOUT:
            status, message = res.status, "time limit reached in the final solve"
    return Result(X, status, iterations, float(0.5 * np.sum(w * x2(X))), w, message, log,
                  outer, mu)

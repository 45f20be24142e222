"""Run GTSAM's optimizers on an rbench :class:`~rbench.graph.model.PoseGraph`.

* :func:`solve_least_squares` -- ``LevenbergMarquardtOptimizer`` (``options.algorithm ==
  "lm"``) or ``GaussNewtonOptimizer`` (``"gn"``), optionally with a robust noise model on
  the loop closures (``robust``, see :func:`graph.build`).
* :func:`solve_gnc` -- ``GncLMOptimizer`` (TLS or GM), weights returned per edge.

Honoured :class:`~rbench.solve.interface.SolveOptions`: ``algorithm``, ``max_iterations``,
``rel_cost_tol`` (GTSAM ``relativeErrorTol``; ``absoluteErrorTol`` is set to
:data:`ABS_ERROR_TOL` so that the relative test decides), ``timeout_s`` (checked after each
iteration by the iteration hook, which aborts ``optimize()``), ``initial``.  Not honoured:
``step_tol`` (GTSAM has no step-size test), ``linear_solver`` (GTSAM uses its default
multifrontal Cholesky with COLAMD ordering).  ``residual="g2o"`` is refused.

Timing: ``solver_time_s`` is the wall time of ``optimize()`` alone (building the graph and
converting values are outside it).  The per-iteration log comes from GTSAM's
``iterationHook`` (one Python call per outer iteration, negligible): cost before/after each
iteration and LM's lambda.  ``step_norm`` is NaN (not recorded: computing it would need a
copy and ``localCoordinates`` of all values inside the timed region); for robust solves
``weight_min``/``weight_mean`` are NaN and ``active_edges`` is the edge count.  GNC's log
(:func:`_gnc_log`) is every inner LM iteration of ``GncLMOptimizer``, numbered on across
its inner solves, with those NaNs and a NaN damping (neither the inner optimizers nor the
weights are exposed before the end).

Status: ``CONVERGED`` when GTSAM's own ``checkConvergence`` holds for the last iteration
(this includes LM giving up at its lambda bound after at least one accepted step; the
message says so), ``MAX_ITERATIONS`` when the cap was hit first, ``TIMEOUT``, ``DIVERGED``
when the error is not finite, ``FAILED`` when GTSAM raised (GN's
``IndeterminateSystemException``; the last iterate is returned) or LM took no step at all
(GTSAM would call that converged: on INTEL-carlone, whose edge 160 has an information
eigenvalue of 2.7e12, every Cholesky at the initial values is declared indeterminate and
LM raises lambda to its bound without moving).
"""
from __future__ import annotations

import dataclasses
import time
from typing import Any

import gtsam
import numpy as np

from rbench.solve.interface import (IterationRecord, SolveOptions, SolveResult, Status,
                                    solver_account)
from rbench.errors import ConfigError
from rbench.robust.mapping import GTSAM_LM
from rbench.graph.model import PoseGraph

from . import graph as G

__all__ = ["ABS_ERROR_TOL", "Run", "solve_least_squares", "solve_gnc", "initial_poses",
           "iteration_log", "optimize", "make_params", "params_account"]

#: GTSAM ``absoluteErrorTol`` (cost units, ½ convention): small so ``rel_cost_tol`` decides.
ABS_ERROR_TOL = GTSAM_LM.absolute_error_tol


class _Timeout(Exception):
    """Raised by the iteration hook to abort ``optimize()`` (pybind11 propagates it)."""


def initial_poses(graph: PoseGraph, options: SolveOptions) -> np.ndarray:
    """Starting poses per ``options.initial`` (the graph's own for ``file``, which is what
    the solve driver hands on); also refuses options GTSAM cannot honour, for callers of
    this module's functions that bypass the driver."""
    if options.residual not in (None, "log"):
        raise ConfigError("the gtsam adapter only supports residual='log' "
                          "(GTSAM's BetweenFactor error is Log(Z^-1 Xi^-1 Xj))")
    if options.initial == "file":
        return np.asarray(graph.poses, dtype=float)
    from rbench.init.strategies import initial_poses as guess

    return guess(graph, options.initial).poses


def _configure(params, options: SolveOptions) -> None:
    params.setMaxIterations(int(options.max_iterations))
    params.setRelativeErrorTol(float(options.rel_cost_tol))
    params.setAbsoluteErrorTol(ABS_ERROR_TOL)
    params.setErrorTol(GTSAM_LM.error_tol)


def make_params(options: SolveOptions):
    """``(params, Optimizer)``: GTSAM's LM (or GN, ``options.algorithm``) parameters
    configured from ``options``, and the optimizer class they are for."""
    if options.algorithm == "lm":
        params, Optimizer = gtsam.LevenbergMarquardtParams(), gtsam.LevenbergMarquardtOptimizer
    else:
        params, Optimizer = gtsam.GaussNewtonParams(), gtsam.GaussNewtonOptimizer
    _configure(params, options)
    return params, Optimizer


def params_account(params) -> dict[str, Any]:
    """The adapter's account of a solve (:func:`rbench.solve.interface.solver_account`),
    read back from the ``LevenbergMarquardtParams`` / ``GaussNewtonParams`` GTSAM was given:
    no step test; the residual is ``BetweenFactor``'s ``Log(Z^-1 Xi^-1 Xj)``."""
    algorithm = "lm" if isinstance(params, gtsam.LevenbergMarquardtParams) else \
        "gn" if isinstance(params, gtsam.GaussNewtonParams) else type(params).__name__
    return solver_account(algorithm=algorithm, max_iterations=params.getMaxIterations(),
                          rel_cost_tol=params.getRelativeErrorTol(), step_tol=None,
                          residual="log", linear_solver=f"{params.getLinearSolverType()}/"
                                                        f"{params.getOrderingType()}")


class _Recorder:
    """Iteration hook: records (iteration, error before, error after, lambda, time),
    enforces the timeout and tells ``on_step`` (:data:`~rbench.solve.interface.OnStep`;
    under GNC, ``outer``: the count of inner LM solves so far, a new one starting where
    GTSAM's iteration count starts again at 1)."""

    def __init__(self, timeout_s: float | None, on_step=None, gnc: bool = False):
        self.timeout_s = timeout_s
        self.rows: list[tuple[int, float, float, float, float]] = []
        self.optimizer = None          # set after construction (for LM's lambda)
        self.t0 = 0.0
        self.timed_out = False
        self.on_step, self.gnc, self.solves = on_step, gnc, 0

    def start(self):
        self.t0 = time.perf_counter()

    def __call__(self, iteration, before, after):
        now = time.perf_counter() - self.t0
        if self.optimizer is None:     # GNC: its inner LM optimizers are not exposed
            lam = float("nan")
        else:                          # GN has no lambda
            lam = self.optimizer.lambda_() if hasattr(self.optimizer, "lambda_") else 0.0
        self.rows.append((int(iteration), float(before), float(after), float(lam), now))
        if self.on_step is not None:
            self.solves += int(iteration) == 1
            self.on_step(int(iteration), float(after), float(lam),
                         **({"outer": self.solves} if self.gnc else {}))
        if self.timeout_s is not None and now > self.timeout_s:
            self.timed_out = True
            raise _Timeout()


def _status(rec: _Recorder, params, options: SolveOptions, final_error: float,
            opt=None) -> tuple[Status, str]:
    if rec.timed_out:
        return Status.TIMEOUT, f"timeout after {rec.rows[-1][4]:.3f} s"
    if not np.isfinite(final_error):
        return Status.DIVERGED, "the error is not finite"
    if not rec.rows:
        return Status.CONVERGED, ""       # initial error <= errorTol (exactly 0)
    gave_up = (isinstance(params, gtsam.LevenbergMarquardtParams) and opt is not None
               and opt.lambda_() >= params.getlambdaUpperBound())
    if gave_up and opt.iterations() == 0:
        # GTSAM counts this as converged (the error did not change), but no step was taken:
        # every linear solve failed (e.g. IndeterminateSystemException) or increased the error
        return Status.FAILED, ("LM took no step: lambda reached its upper bound "
                               f"({params.getlambdaUpperBound():g}) at the initial values")
    it, before, after = rec.rows[-1][:3]
    msg = "LM stopped at its lambda upper bound" if gave_up else ""
    if gtsam.checkConvergence(params, before, after):
        return Status.CONVERGED, msg
    if it >= options.max_iterations:
        return Status.MAX_ITERATIONS, msg
    return Status.FAILED, msg or "GTSAM stopped without meeting its convergence test"


def iteration_log(rec: _Recorder, m: int, robust: bool,
                  lambda0: float) -> tuple[IterationRecord, ...]:
    if not rec.rows:
        return ()
    wmin = wmean = float("nan") if robust else 1.0
    out = [IterationRecord(0, rec.rows[0][1], 0.0, lambda0, m, wmin, wmean, 0.0)]
    for it, _, after, lam, t in rec.rows:
        out.append(IterationRecord(it, after, float("nan"), lam, m, wmin, wmean, t))
    return tuple(out)


def _gnc_log(rec: _Recorder, m: int, lambda0: float) -> tuple[IterationRecord, ...]:
    """GNC's log: every inner LM iteration (the iteration hook sees them all), numbered on
    across the inner solves as the NumPy engine's GNC log is, after row 0 (the first
    solve's starting cost).  ``cost`` is the inner solve's weighted cost; ``damping``
    (after row 0), ``weight_min`` and ``weight_mean`` are NaN: ``GncOptimizer`` exposes
    neither its inner optimizers nor its weights before the end."""
    return tuple(dataclasses.replace(r, iteration=k)
                 for k, r in enumerate(iteration_log(rec, m, True, lambda0)))


def solve_least_squares(graph: PoseGraph, options: SolveOptions | None = None, robust=None,
                        *, gauge: str = "prior", on_step=None) -> SolveResult:
    """Least squares (or M-estimation with ``robust``) with GTSAM LM or GN.

    ``robust`` is passed to :func:`graph.build`: an mEstimator (applied to loop closures)
    or ``(mEstimator, mask)``.  ``cost`` is ``factor_graph.error(result)`` (½ convention,
    robust if ``robust``, gauge factors included; they are ~0); ``extra["rbench_cost"]`` is
    rbench's plain ½ Σ rᵀΩr at the result.  ``on_step``: told each iteration
    (:func:`optimize`).
    """
    options = options or SolveOptions()
    P0 = initial_poses(graph, options)
    fg, values, info = G.build(graph, robust=robust, gauge=gauge, poses=P0)
    run = optimize(fg, values, options, on_step)
    cost = float(fg.error(run.result))
    poses = G.poses_from_values(run.result, graph.dim, graph.n_poses)
    status, msg = run.outcome(options, cost)
    return SolveResult(
        poses=poses, status=status, iterations=int(run.opt.iterations()),
        solver_time_s=run.solver_time, cost=cost, weights=None, message=msg,
        extra=run.extra(graph, fg, info, poses, cost),
        log=iteration_log(run.rec, graph.n_edges, robust is not None, run.lambda0))


@dataclasses.dataclass
class Run:
    """One ``optimize()`` of :func:`optimize`: the result values, the optimizer and its
    parameters, the iteration recorder, the wall time of ``optimize()`` and GTSAM's error
    message if it raised."""

    result: Any
    opt: Any
    params: Any
    rec: _Recorder
    lambda0: float
    solver_time: float
    error: str = ""

    def outcome(self, options: SolveOptions, cost: float) -> tuple[Status, str]:
        """Status and message (module doc, "Status")."""
        if self.error:
            return Status.FAILED, f"GTSAM raised: {self.error}"
        return _status(self.rec, self.params, options, cost, self.opt)

    def extra(self, graph: PoseGraph, fg, info: dict, poses: np.ndarray,
              cost: float) -> dict[str, Any]:
        return {
            "rbench_cost": G.rbench_cost(graph, poses),
            "initial_cost": float(self.rec.rows[0][1]) if self.rec.rows else cost,
            "gauge": info["gauge"], "gauge_vertices": info["gauge_vertices"].tolist(),
            "gauge_error": float(sum(fg.at(int(s)).error(self.result)
                                     for s in info["gauge_slots"])),
            "optimizer": type(self.opt).__name__, **params_account(self.params),
        }


def optimize(fg, values, options: SolveOptions, on_step=None) -> Run:
    """GTSAM's LM (or GN, ``options.algorithm``) on ``fg`` from ``values``, configured and
    timed as the module doc says; ``on_step`` (:data:`~rbench.solve.interface.OnStep`) is
    told each iteration from the iteration hook."""
    rec = _Recorder(options.timeout_s, on_step)
    params, Optimizer = make_params(options)
    lambda0 = params.getlambdaInitial() if options.algorithm == "lm" else 0.0
    params.iterationHook = rec
    opt = Optimizer(fg, values, params)
    rec.optimizer = opt
    rec.start()
    error = ""
    try:
        result = opt.optimize()
    except _Timeout:
        result = opt.values()
    except RuntimeError as exc:        # e.g. GN's IndeterminateSystemException
        result, error = opt.values(), " ".join(str(exc).split())[:300]
    return Run(result, opt, params, rec, lambda0, time.perf_counter() - rec.t0, error)


# ----------------------------------------------------------------------------- GNC
def _known_inlier_edges(graph: PoseGraph, known_inliers) -> np.ndarray:
    """Edge indices declared inliers: ``"odometry"`` = every edge that is not a loop closure
    (odometry and priors); ``None``/``"none"`` = no edge; else a bool mask or indices."""
    if known_inliers is None or (isinstance(known_inliers, str) and known_inliers == "none"):
        return np.zeros(0, np.int64)
    if isinstance(known_inliers, str):
        if known_inliers != "odometry":
            raise ConfigError(f"known_inliers must be 'odometry', 'none', a mask or indices, "
                              f"got {known_inliers!r}")
        return np.flatnonzero(~graph.loop_mask)
    k = np.asarray(known_inliers)
    if k.dtype == bool:
        if k.shape != (graph.n_edges,):
            raise ConfigError(f"known_inliers mask has shape {k.shape}, expected "
                              f"({graph.n_edges},)")
        return np.flatnonzero(k)
    return np.unique(k.astype(np.int64))


_LOSSES = {"TLS": "TLS", "GM": "GM"}


def gnc_account(params) -> dict[str, Any]:
    """The account of a ``GncLMOptimizer`` run, read back from its ``GncLMParams``: the
    inner LM's (:func:`params_account`) and GNC's own ``lambdaStep`` and ``maxIterations``;
    its schedule is GTSAM's (the reference, ``gtsam``)."""
    return {**params_account(params.baseOptimizerParams), "gnc_schedule": "gtsam",
            "gnc_step": float(params.lambdaStep), "gnc_max_outer": int(params.maxIterations)}


def solve_gnc(graph: PoseGraph, options: SolveOptions | None = None, loss: str = "TLS",
              barc_sq: float | None = None, known_inliers="odometry", *,
              max_outer_iterations: int | None = None, lambda_step: float | None = None,
              gauge: str = "prior", on_step=None) -> SolveResult:
    """Graduated non-convexity with ``gtsam.GncLMOptimizer``.

    Parameters
    ----------
    loss : {"TLS", "GM"}
    barc_sq : float, optional
        ``setInlierCostThresholds(barc_sq)`` -- a threshold on the factor error ½x² (so
        c̄ = √(2·barc_sq) in σ units); default GTSAM's ½·χ²⁻¹(0.99, d).
    known_inliers : "odometry", "none", bool mask or edge indices
        Edges whose weight is fixed at 1; gauge factors are always known inliers.
    max_outer_iterations : int, optional
        GNC outer iterations (GTSAM default 100).
    lambda_step : float, optional
        Factor of the GNC control parameter per outer iteration (GTSAM default 1.4).

    ``options`` configure the inner LM (max_iterations, rel_cost_tol); ``timeout_s`` is
    checked after every inner iteration (on timeout the initial poses are returned).
    ``on_step`` is told every inner LM iteration with its solve's count as ``outer`` (1:
    the initial least-squares solve, as rbench's loop counts; the lambda is NaN and the
    weights unknown: GTSAM exposes neither before the end).

    Returns a :class:`SolveResult` with ``weights`` per edge, ``iterations`` = GNC outer
    iterations (inner LM runs after the initial least-squares run), ``cost`` = the final
    weighted cost Σ w u (½ convention), and in ``extra``: ``inner_iterations`` (total),
    ``runs`` (inner iterations and final cost per LM run), ``gnc_first_cost`` and
    ``gnc_first_iterations`` (the first run's, as rbench's loops record it), ``barc_sq``, ``l2_cost``.
    """
    options = options or SolveOptions()
    if loss not in _LOSSES:
        raise ConfigError(f"loss must be 'TLS' or 'GM', got {loss!r}")
    P0 = initial_poses(graph, options)
    fg, values, info = G.build(graph, gauge=gauge, poses=P0)
    if gauge == "constrained":
        raise ConfigError("gauge='constrained' does not hold under GNC (GNC rebuilds the noise "
                          "model as a plain Gaussian); use 'prior' or 'equality'")
    edge_slots = info["edge_slots"]
    inl_edges = _known_inlier_edges(graph, known_inliers)
    slots = np.union1d(edge_slots[inl_edges], info["gauge_slots"]).astype(int).tolist()

    base = gtsam.LevenbergMarquardtParams()
    _configure(base, options)
    rec = _Recorder(options.timeout_s, on_step, gnc=True)
    base.iterationHook = rec
    params = gtsam.GncLMParams(base)
    params.setLossType(getattr(gtsam.GncLossType, _LOSSES[loss]))
    if slots:
        params.setKnownInliers(slots)
    if max_outer_iterations is not None:
        params.maxIterations = int(max_outer_iterations)   # setMaxIterations prints a warning
    if lambda_step is not None:
        params.setLambdaStep(float(lambda_step))
    opt = gtsam.GncLMOptimizer(fg, values, params)
    if barc_sq is not None:
        opt.setInlierCostThresholds(float(barc_sq))
    rec.start()
    error = ""
    try:
        result = opt.optimize()
    except _Timeout:
        result, error = None, "timeout"
    except RuntimeError as exc:
        result, error = None, " ".join(str(exc).split())[:300]
    solver_time = time.perf_counter() - rec.t0

    runs: list[dict[str, float]] = []
    for it, _, after, _, _ in rec.rows:
        if it == 1 or not runs:
            runs.append({"iterations": 0, "cost": float("nan")})
        runs[-1]["iterations"] = it
        runs[-1]["cost"] = after
    outer = max(len(runs) - 1, 0)
    log = _gnc_log(rec, graph.n_edges, base.getlambdaInitial())
    thresholds = np.asarray(opt.getInlierCostThresholds(), dtype=float).ravel()
    extra: dict[str, Any] = {
        "loss": loss, "inner_iterations": int(sum(r["iterations"] for r in runs)),
        "runs": runs, "barc_sq": float(thresholds[0]) if thresholds.size else None,
        "known_inlier_edges": int(inl_edges.size), "gauge": info["gauge"],
        "gauge_vertices": info["gauge_vertices"].tolist(), **gnc_account(params),
    }
    if runs:                           # the least-squares solve GncOptimizer starts with
        extra.update(gnc_first_cost=runs[0]["cost"], gnc_first_iterations=runs[0]["iterations"])
    if result is None:
        timeout = error == "timeout"
        return SolveResult(poses=P0.copy(), status=Status.TIMEOUT if timeout else Status.FAILED,
                           iterations=outer, solver_time_s=solver_time, cost=float("nan"),
                           weights=None, extra=extra, log=log,
                           message=(f"timeout after {solver_time:.3f} s" if timeout
                                    else f"GTSAM raised: {error}"))
    w_all = np.asarray(opt.getWeights(), dtype=float)
    u = G.edge_errors(fg, result, range(fg.size()))
    cost = float(np.dot(w_all, u))
    poses = G.poses_from_values(result, graph.dim, graph.n_poses)
    extra["l2_cost"] = G.rbench_cost(graph, poses)
    if not np.isfinite(cost):
        status = Status.DIVERGED
    elif outer >= params.maxIterations:
        status = Status.MAX_ITERATIONS
    else:
        status = Status.CONVERGED
    return SolveResult(poses=poses, status=status, iterations=outer,
                       solver_time_s=solver_time, cost=cost, weights=w_all[edge_slots],
                       extra=extra, log=log)

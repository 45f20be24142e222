"""``--adapter gtsam``: GTSAM behind rbench's adapter interface.

* IRLS methods: ``LevenbergMarquardtOptimizer`` / ``GaussNewtonOptimizer`` with the mapped
  mEstimator (``rbench.robust.mapping.map_kernel(kernel, "gtsam")``) wrapped around the full
  Gaussian noise model of every robustified edge (``noiseModel.Robust``).  Final weights are
  GTSAM's own ``mEstimator.weight(x)`` at the final whitened norms (the weight GTSAM's next
  linearization would apply).
* GNC: ``GncLMOptimizer`` (TLS or GM), threshold ``setInlierCostThresholds(c̄²/2)``
  (``rbench.robust.mapping.map_gnc``), known inliers = the edges the method does not robustify
  (odometry by default), ``lambdaStep`` = ``MethodSpec.gnc_step``, ``maxIterations`` =
  ``gnc_max_outer``.  GTSAM has one GNC schedule -- its own, the reference one (every inner
  solve restarts from the initial values), which every adapter runs for ``gnc-tls`` /
  ``gnc-gm``; the variants (``gnc-tls-restart``, ``gnc-tls-fast-gate``, ...) are refused.
* Switchable constraints (``sc``, the linear switch): a ``CustomFactor`` per switchable
  edge on its poses and a scalar switch, with a ``PriorFactorDouble`` per switch, solved by
  LM / GN (:mod:`.switchable`, which says why not ``sc-sigmoid``); the weights are the
  final switch values.  Max-mixture: unsupported.

* Problem (:mod:`.graph`): ``BetweenFactorPose2/3`` with the full information, and the
  gauge as GTSAM's examples (``Pose2SLAMExample_g2o.py``, ``Pose3SLAMExample_g2o.py``) and
  users hold it: a tight ``PriorFactorPose*`` on the first pose (``graph.fixed``'s
  vertices when the graph names them), not a hard ``NonlinearEquality`` constraint.  The
  optimum is the same (between factors do not see a global transformation), and GTSAM runs
  the factor graph its users run: ``benchmarks/fairness.py`` times the adapter against
  ``gtsam.readG2o`` + that prior on the same file (BENCHMARKS.md "Fairness").

The library is imported only in the solves (:meth:`GtsamAdapter.available` finds it
without importing it), so that listing adapters, or a run on another back-end, never
imports GTSAM.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from rbench.graph.model import PoseGraph
from rbench.robust import gnc
from rbench.robust.mapping import map_gnc, map_kernel
from rbench.solve.backend import Backend, BaseProblem
from rbench.solve.interface import (NATIVE, OUTER_LOOP, Availability, Capabilities, Job,
                                    SolveResult, Status, Support)


def _refuse(method, options) -> str | None:
    """GTSAM's GNC is ``GncLMOptimizer``: its own schedule, its own first control
    parameter; the variants run on the other back-ends, never silently as GTSAM's."""
    if method.strategy == "gnc" and method.gnc_mu0 != "all":
        return ("gtsam runs GNC as GncLMOptimizer, which computes its first control "
                "parameter itself (initializeMu, over every factor); gnc_mu0 = "
                f"{method.gnc_mu0!r} runs on numpy, g2o and ceres")
    if method.strategy == "gnc" and options is not None and options.algorithm != "lm":
        return ("gtsam runs GNC as GncLMOptimizer, whose inner solves are Levenberg-Marquardt; "
                f"algorithm={options.algorithm!r} is refused (g2o runs GNC's loop with "
                "Gauss-Newton inner solves)")
    if method.strategy == "gnc" and method.gnc_schedule != "gtsam":
        return (f"gtsam runs GNC as GncLMOptimizer, whose schedule is its own ('gtsam', "
                f"the reference: gnc-{'tls' if method.kernel == 'tls' else 'gm'}); "
                f"{method.label} runs on numpy, g2o and ceres")
    return None


CAPABILITIES = Capabilities(
    strategies={"irls": Support(NATIVE), "gnc": Support(NATIVE), "sc": Support(NATIVE),
                "sc-sigmoid": Support("unsupported", (
                    "gtsam runs sc (the linear switch) only: a GTSAM double cannot be "
                    "clipped to the sigmoid's [-10, 10] as Vertigo's switch is, and without "
                    "it LM ends at other minima")),
                "max-mixture": Support("unsupported",
                                       "gtsam has no max-mixture implementation in rbench"),
                **{s: Support(OUTER_LOOP) for s in ("adaptive-barron", "gnc-barron", "*")}},
    kernel=lambda k: map_kernel(k, "gtsam"), gnc=lambda k: map_gnc(k, "gtsam"),
    residuals=("log",), options={"residual": "log"},
    refusals={"residual": "the gtsam adapter only supports residual='log' (GTSAM's "
                          "BetweenFactor error is Log(Z^-1 Xi^-1 Xj))",
              "step_tol": "gtsam has no step_tol: GTSAM's optimizers have no step-size test "
                          "(they stop on relative / absolute error decrease)",
              "linear_solver": "gtsam has no linear_solver option in rbench: GTSAM runs its "
                               "multifrontal Cholesky (COLAMD ordering)"},
    refuse=_refuse)


class GtsamAdapter(Backend):
    """``--adapter gtsam``."""

    name = "gtsam"
    #: initial-guess strategies this adapter offers rbench (:func:`rbench.plugins.initial_guesses`)
    initial_guesses = ("lago",)

    def available(self) -> Availability:
        """Installed (found on the path, with its version), not imported: every run's record
        lists every back-end's version (rbench.run.record.environment), and importing GTSAM
        costs 0.2-0.4 s a process; a GTSAM that is installed but fails to import fails the
        run that asks for it, with the import error as its message."""
        from importlib import metadata, util

        try:
            found = util.find_spec("gtsam") is not None
        except (ImportError, ValueError) as exc:   # a finder that refuses it, a bad entry
            return Availability(False, f"gtsam is not importable ({exc}); pip install gtsam")
        if not found:  # pragma: no cover - gtsam is a core dependency
            return Availability(False, "gtsam is not installed; pip install gtsam")
        return Availability(True, "", {"gtsam": metadata.version("gtsam")})

    def capabilities(self) -> Capabilities:
        return CAPABILITIES

    def initial_guess(self, strategy: str, graph: PoseGraph, use: np.ndarray) -> np.ndarray:
        """The poses of ``strategy`` (``lago``: :func:`.lago.lago`) from the edges ``use``."""
        from .lago import lago

        return lago(graph, use)

    def problem(self, job: Job) -> "GtsamProblem":
        return GtsamProblem(job)


class GtsamProblem(BaseProblem):
    """The job's graph for GTSAM: its native solves (LM / GN with a robust noise model,
    ``GncLMOptimizer``, switchable constraints), and for rbench's outer loops a plain
    least-squares problem per inner solve whose edges carry the information ``w Ω``
    (edges of weight 0 left out, as the g2o and Ceres adapters do), started from the
    loop's estimate, under the job's deadline."""

    def __init__(self, job: Job):
        self.job = job
        self.x2 = job.graph.mahalanobis_sq
        self._solver_time = 0.0

    @property
    def solver_time_s(self) -> float:
        return self._solver_time

    @property
    def extra(self) -> dict:
        """The account of the inner solves (:func:`.solve.params_account`), read back from
        the parameters a full inner solve is given; a native solve's result has its own."""
        from .solve import make_params, params_account

        return params_account(make_params(self.job.options)[0])

    def inner(self, x_from, w, cap):
        from .solve import solve_least_squares

        j, g = self.job, self.job.graph
        left = j.time_left()
        if left is not None and left <= 0:
            return gnc.Inner(np.asarray(x_from, float), Status.TIMEOUT, 0,
                             "time limit reached")
        w = np.asarray(w, float)
        keep = w > 0
        sub = g.edge_subset(keep, poses=np.asarray(x_from, float))
        sub = sub.replace(information=sub.information * w[keep, None, None])
        res = solve_least_squares(sub, dataclasses.replace(
            j.options, initial="file", timeout_s=left,
            max_iterations=cap or j.options.max_iterations), on_step=j.on_step)
        self._solver_time += res.solver_time_s
        return gnc.Inner(res.poses, res.status, res.iterations, res.message, res.log)

    def native(self) -> SolveResult:
        import gtsam

        from .solve import solve_gnc, solve_least_squares

        j, g = self.job, self.job.graph
        m = j.method
        if m.strategy == "sc":
            from .switchable import solve_switchable

            return solve_switchable(g, j.mapped, j.options, on_step=j.on_step)
        if m.strategy == "gnc":
            res = solve_gnc(g, j.options, loss=j.mapped.loss.upper(),
                            barc_sq=j.mapped.library_threshold, known_inliers=~j.robust,
                            max_outer_iterations=m.gnc_max_outer, lambda_step=m.gnc_step,
                            on_step=j.on_step)
            return res                 # its extra: GncLMParams' account, schedule gtsam
        if j.kernel.name == "l2":      # every edge weighs 1, as on every other adapter
            return dataclasses.replace(solve_least_squares(g, j.options, on_step=j.on_step),
                                       weights=np.ones(g.n_edges))
        mest = getattr(gtsam.noiseModel.mEstimator, j.mapped.name)(*j.mapped.args)
        res = solve_least_squares(g, j.options, robust=(mest, j.robust), on_step=j.on_step)
        x = np.sqrt(g.mahalanobis_sq(res.poses))
        w = np.ones(g.n_edges)
        w[j.robust] = [mest.weight(float(v)) for v in x[j.robust]]
        return dataclasses.replace(res, weights=w)

"""``--adapter gtsam``: GTSAM behind rbench's adapter interface.

* IRLS methods: ``LevenbergMarquardtOptimizer`` / ``GaussNewtonOptimizer`` with the mapped
  mEstimator (``rbench.robust.mapping.map_kernel(kernel, "gtsam")``) wrapped around the full
  Gaussian noise model of every robustified edge (``noiseModel.Robust``).  Final weights are
  GTSAM's own ``mEstimator.weight(x)`` at the final whitened norms (the weight GTSAM's next
  linearization would apply).
* GNC: ``GncLMOptimizer`` (TLS or GM), threshold ``setInlierCostThresholds(c̄²/2)``
  (``rbench.robust.mapping.map_gnc``), known inliers = the edges the method does not robustify
  (odometry by default), ``lambdaStep`` = ``MethodSpec.gnc_step``, ``maxIterations`` =
  ``gnc_max_outer``.  GTSAM has one GNC schedule -- its own (every inner solve restarts from
  the initial values); ``MethodSpec.gnc_schedule`` cannot change it, so the record says
  ``gnc_schedule: "gtsam"`` whatever was asked (compare with ``--adapter numpy
  --gnc-schedule gtsam`` for like-for-like runs).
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

The library is imported only in :meth:`GtsamAdapter.available` / :meth:`solve`, so that
listing adapters never imports GTSAM.
"""
from __future__ import annotations

import dataclasses
import time

import numpy as np

from rbench.robust import adaptive, gnc, switchable
from rbench.solve.interface import Availability, SolveOptions, SolveResult, Status, start_poses
from rbench.errors import ConfigError
from rbench.robust.mapping import library_support, map_gnc, map_kernel
from rbench.robust.methods import MethodSpec
from rbench.graph.model import PoseGraph


class GtsamAdapter:
    """``--adapter gtsam``."""

    name = "gtsam"
    #: initial-guess strategies this adapter offers rbench (:func:`rbench.plugins.initial_guesses`)
    initial_guesses = ("lago",)

    def available(self) -> Availability:
        try:
            import gtsam
        except ImportError as exc:  # pragma: no cover - gtsam is a core dependency
            return Availability(False, f"gtsam is not importable ({exc}); pip install gtsam")
        from importlib import metadata

        return Availability(True, "", {"gtsam": metadata.version("gtsam")})

    def supports(self, method: MethodSpec) -> bool | str:
        return library_support(method, "gtsam")

    def initial_guess(self, strategy: str, graph: PoseGraph, use: np.ndarray) -> np.ndarray:
        """The poses of ``strategy`` (``lago``: :func:`.lago.lago`) from the edges ``use``."""
        from .lago import lago

        return lago(graph, use)

    def solve(self, graph: PoseGraph, method: MethodSpec, options: SolveOptions) -> SolveResult:
        ok = self.supports(method)
        if ok is not True:
            raise ConfigError(str(ok))
        import gtsam

        from .solve import solve_gnc, solve_least_squares

        if method.strategy == "sc":
            from .switchable import solve_switchable

            return solve_switchable(graph, switchable.switch_parameters(method, graph), options)
        kernel = method.make_kernel(graph.tangent_dim)
        robust = method.robust_mask(graph)
        if method.strategy in adaptive.STRATEGIES:
            return self._adaptive(graph, method, options, float(kernel.threshold), robust)
        if method.strategy == "gnc":
            g = map_gnc(kernel, "gtsam")
            res = solve_gnc(graph, options, loss=g.loss.upper(), barc_sq=g.library_threshold,
                            known_inliers=~robust, max_outer_iterations=method.gnc_max_outer,
                            lambda_step=method.gnc_step)
            res.extra.update(gnc_schedule="gtsam", library_call=g.call)
            return res
        m = map_kernel(kernel, "gtsam")
        if kernel.name == "l2":
            res = solve_least_squares(graph, options)
            res.extra["library_call"] = m.call
            return res
        mest = getattr(gtsam.noiseModel.mEstimator, m.name)(*m.args)
        res = solve_least_squares(graph, options, robust=(mest, robust))
        x = np.sqrt(graph.mahalanobis_sq(res.poses))
        w = np.ones(graph.n_edges)
        w[robust] = [mest.weight(float(v)) for v in x[robust]]
        res.extra["library_call"] = m.call
        return dataclasses.replace(res, weights=w)

    def _adaptive(self, graph: PoseGraph, method: MethodSpec, options: SolveOptions, c: float,
                  robust: np.ndarray) -> SolveResult:
        """``adaptive-barron`` / ``gnc-barron``: rbench's outer loop (:func:`rbench.robust.adaptive.run`)
        around GTSAM's LM with fixed per-edge weights -- each inner solve is a plain GTSAM
        least-squares problem whose edges carry the information ``w Ω`` (edges of weight 0
        left out, as the g2o and Ceres adapters do), started from the loop's estimate, under
        one deadline for the whole method."""
        from .solve import solve_least_squares

        t0 = time.perf_counter()
        solver_time = 0.0
        x0 = start_poses(graph, options)

        def inner(x_from, w, cap):
            nonlocal solver_time
            left = None if options.timeout_s is None else \
                options.timeout_s - (time.perf_counter() - t0)
            if left is not None and left <= 0:
                return gnc.Inner(np.asarray(x_from, float), Status.TIMEOUT, 0,
                                 "time limit reached")
            w = np.asarray(w, float)
            keep = w > 0
            sub = graph.edge_subset(keep, poses=np.asarray(x_from, float))
            sub = sub.replace(information=sub.information * w[keep, None, None])
            res = solve_least_squares(sub, dataclasses.replace(
                options, initial="file", timeout_s=left,
                max_iterations=cap or options.max_iterations))
            solver_time += res.solver_time_s
            return gnc.Inner(res.poses, res.status, res.iterations, res.message, res.log)

        out = adaptive.run(method, c, graph.tangent_dim, robust, x0, inner,
                           graph.mahalanobis_sq)
        extra = {**out.extra(), "library_call": "gtsam.LevenbergMarquardtOptimizer per inner "
                 "solve, information w*Omega (rbench.robust.adaptive outer loop)"}
        return SolveResult(poses=out.poses, status=out.status, iterations=out.iterations,
                           solver_time_s=solver_time, cost=out.cost, weights=out.weights,
                           message=out.message, log=tuple(out.log), extra=extra)

"""``--adapter gtsam``: GTSAM behind rbench's adapter interface.

* IRLS methods: ``LevenbergMarquardtOptimizer`` / ``GaussNewtonOptimizer`` with the mapped
  mEstimator (``rbench.mapping.map_kernel(kernel, "gtsam")``) wrapped around the full
  Gaussian noise model of every robustified edge (``noiseModel.Robust``).  Final weights are
  GTSAM's own ``mEstimator.weight(x)`` at the final whitened norms (the weight GTSAM's next
  linearization would apply).
* GNC: ``GncLMOptimizer`` (TLS or GM), threshold ``setInlierCostThresholds(c̄²/2)``
  (``rbench.mapping.map_gnc``), known inliers = the edges the method does not robustify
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

import numpy as np

from rbench import switchable
from rbench.adapter import Availability, SolveOptions, SolveResult
from rbench.errors import ConfigError
from rbench.mapping import library_support, map_gnc, map_kernel
from rbench.methods import MethodSpec
from rbench.model import PoseGraph


class GtsamAdapter:
    """``--adapter gtsam``."""

    name = "gtsam"

    def available(self) -> Availability:
        try:
            import gtsam
        except ImportError as exc:  # pragma: no cover - gtsam is a core dependency
            return Availability(False, f"gtsam is not importable ({exc}); pip install gtsam")
        from importlib import metadata

        return Availability(True, "", {"gtsam": metadata.version("gtsam")})

    def supports(self, method: MethodSpec) -> bool | str:
        return library_support(method, "gtsam")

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

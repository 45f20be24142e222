"""``--adapter g2o``: rbench's methods on g2o (``g2opy``), behind the adapter interface.

* **Problem**: :mod:`.graph` (vertices, full information converted to g2o's residual
  convention, gauge = ``graph.fixed`` or vertex 0, exact sparse Cholesky).  The gauge is
  the g2o way: the vertex is ``set_fixed`` (left out of the optimization), as g2o's
  examples (``tutorial_slam2d``: ``firstRobotPose->setFixed(true)``) and its command-line
  tool (a vertex of ``findGauge()`` fixed) do; ``benchmarks/fairness.py`` times the
  adapter against ``SparseOptimizer.load`` of the same file with its first vertex fixed.
* **IRLS** (``strategy="irls"``): g2o's own robust kernel from
  ``map_kernel(kernel, "g2o")`` (the threshold-mapping layer, never re-derived here) on the
  robustified edges: loop closures, or every edge with ``robustify="all"``.  Kernels g2o
  lacks or gets wrong (dcs, l2-deadzone, arctan, tolerant, barron) are refused:
  ``supports()`` returns the mapping's note and ``solve()`` raises :class:`ConfigError`.
* **GNC** (TLS, GM): rbench's outer loop :func:`rbench.robust.gnc.run` (the NumPy engine's, same
  schedules; ``gtsam`` is GncOptimizer's loop around g2o's LM, not GTSAM's LM), each inner
  solve a g2o ``optimize()`` (fresh LM damping each time) with the information matrices
  scaled by the GNC weights and the zero-weight edges taken out of the optimization
  (:data:`PRUNE`).  With ``algorithm="gn"`` the inlier sets equal
  NumPy's (manhattan2d-1k and a 10x10 sphere at 50 %: identical).  With g2o's LM the
  default 3 inner iterations of the "restart" schedule lag the weights: g2o starts LM at
  ``1e-5 * max diag(H)`` (absolute damping, not exposed by g2opy) where NumPy starts at
  ``1e-6 * diag(H)``, so 3 g2o iterations move much less.  Measured at 50 %:
  manhattan2d-1k 19 of 912 loop closures classified differently from NumPy (precision
  0.948 vs 0.983), 10x10 sphere 47 (0.657 vs 1.0), M3500 47 (0.977 vs 0.999); with
  ``gnc_inner_iterations=10`` none, none and 5.
* **adaptive-barron / gnc-barron**: rbench's outer loop :func:`rbench.robust.adaptive.run` (α from
  the residuals each outer iteration, or annealed), with the same inner solve as GNC.
* **Weights** in the result: g2o does not expose the weights it used (P6:
  ``robustify()`` is a no-op from Python), so for IRLS they are the canonical kernel's
  ``w(x)`` at the final residuals, ``x² = chi2`` of the edge without kernel (1 on edges
  without kernel; L2: all 1); for GNC the final GNC weights.
* **Cost**: GTSAM's ½ convention, ``½ Σ ρ(x²)`` = half of g2o's robust chi2 (GNC: ``½ Σ w
  x²``).  ``solver_time_s`` is the wall time of g2o's ``optimize()`` calls alone.
* **Options**: ``algorithm`` (LM / GN), ``max_iterations``, ``rel_cost_tol`` (g2o's
  relative chi2 gain test), ``timeout_s`` (from the start of ``solve``; g2o runs in
  chunks, see :func:`.graph.optimize`), ``initial``.  Not honoured: ``step_tol`` (g2o
  exposes no step), ``linear_solver`` (NumPy engine only).
* **Residual**: g2o only has its own convention (2D ``(x, y, theta)`` of
  ``Z^-1 Xi^-1 Xj``; 3D translation + quaternion vector part; :attr:`G2oAdapter.residual`).
  ``residual="log"`` (the default) runs g2o's residual anyway -- it is the library's
  convention -- and every result records ``extra["residual"] = "g2o"``.  Clean optima
  differ from the Log-residual ones by < 0.1 mm (sphere3d-2500: 9e-5 m), and equal the
  NumPy engine's with ``residual="g2o"`` (cost to 1e-15, poses to 2e-6 m at relative cost
  tolerance 1e-12; ``tests/test_g2o_backend.py``).
"""
from __future__ import annotations

import time
from importlib import metadata

import numpy as np

from rbench.robust import adaptive, gnc
from rbench.solve.interface import Availability, SolveOptions, SolveResult, start_poses
from rbench.errors import ConfigError
from rbench.robust.mapping import library_support, map_gnc, map_kernel
from rbench.robust.methods import MethodSpec
from rbench.graph.model import PoseGraph

INSTALL_HINT = "g2opy is not installed: pip install -e .[g2o]"
#: GNC: zero-weight edges leave the optimization (level 1) rather than staying in the
#: normal equations with a zero information block; 4-8x faster, same iterates
#: (:func:`.graph.set_weights`).
PRUNE = True


class G2oAdapter:
    """``--adapter g2o``."""

    name = "g2o"
    #: the residual convention g2o minimises, whatever ``SolveOptions.residual`` says
    #: (:func:`rbench.graph.crosscheck.adapter_residual` compares with NumPy in this one)
    residual = "g2o"

    def available(self) -> Availability:
        try:
            import g2opy  # noqa: F401  (the check itself)
        except ImportError:
            return Availability(False, INSTALL_HINT)
        from .graph import LINEAR_SOLVER

        try:
            version = metadata.version("g2opy")
        except metadata.PackageNotFoundError:
            version = "unknown"
        return Availability(True, "", {"g2opy": version, "linear_solver": LINEAR_SOLVER})

    def supports(self, method: MethodSpec) -> bool | str:
        return library_support(method, "g2o")

    def solve(self, graph: PoseGraph, method: MethodSpec, options: SolveOptions) -> SolveResult:
        ok = self.supports(method)
        if ok is not True:
            raise ConfigError(str(ok))
        from . import graph as G

        t0 = time.perf_counter()
        deadline = None if options.timeout_s is None else t0 + options.timeout_s
        x0 = start_poses(graph, options)
        gg = G.build(graph, x0, options.algorithm)
        robust = method.robust_mask(graph)
        kernel = method.make_kernel(graph.tangent_dim)
        extra = {"residual": "g2o", "linear_solver": G.LINEAR_SOLVER,
                 "optimizer": "levenberg" if options.algorithm == "lm" else "gauss-newton"}

        def inner(x_from, w, cap):
            """g2o's solve with fixed weights: what the shared outer loops drive."""
            G.set_poses(gg, x_from)
            G.set_weights(gg, w, prune=PRUNE)
            run = G.optimize(gg, cap or options.max_iterations, options.rel_cost_tol,
                             deadline, t0, weights=w)
            return gnc.Inner(G.get_poses(gg), run.status, run.iterations, run.message,
                             run.log)

        x2 = lambda P: G.x2(graph, gg.information, P)   # noqa: E731
        if method.strategy in adaptive.STRATEGIES or method.strategy == "gnc":
            if method.strategy == "gnc":
                g = map_gnc(kernel, "g2o")
                out = gnc.run(g.loss, g.threshold ** 2, robust, x0, inner, x2, method)
                extra.update(gnc_outer_iterations=out.outer_iterations, gnc_mu_final=out.mu,
                             g2o_call=g.call)
            else:
                out = adaptive.run(method, float(kernel.threshold), graph.tangent_dim,
                                   robust, x0, inner, x2)
                extra.update(out.extra())
            poses, status, iterations, cost, weights = (out.poses, out.status,
                                                        out.iterations, out.cost, out.weights)
            message, log = out.message, out.log
        else:
            lk = map_kernel(kernel, "g2o")
            G.set_kernel(gg, robust, lk.name, lk.args)
            run = G.optimize(gg, options.max_iterations, options.rel_cost_tol, deadline, t0)
            poses = G.get_poses(gg)
            weights = np.ones(graph.n_edges)
            weights[robust] = kernel.weight(np.sqrt(x2(poses)[robust]))
            status, iterations, message, log = run.status, run.iterations, run.message, run.log
            cost = 0.5 * run.final_chi2
            extra.update(initial_cost=0.5 * run.initial_chi2, g2o_call=lk.call)
        return SolveResult(poses=poses, status=status, iterations=iterations,
                           solver_time_s=gg.solver_time_s, cost=float(cost), weights=weights,
                           message=message, log=tuple(log), extra=extra)

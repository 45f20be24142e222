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
  ``supports()`` returns the mapping's note and ``solve()`` raises :class:`ConfigError`
  (the solve driver reads :data:`CAPABILITIES`).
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
  chunks, see :func:`.graph.optimize`), ``initial``.  Refused when given (the record
  says null): ``step_tol`` (g2o exposes no step), ``linear_solver`` (NumPy engine only).
* **Residual**: g2o only has its own convention (2D ``(x, y, theta)`` of
  ``Z^-1 Xi^-1 Xj``; 3D translation + quaternion vector part; ``Capabilities.options``).
  Unset, ``residual`` resolves to ``"g2o"`` (the record says so); ``residual="log"`` is
  refused.  Clean optima
  differ from the Log-residual ones by < 0.1 mm (sphere3d-2500: 9e-5 m), and equal the
  NumPy engine's with ``residual="g2o"`` (cost to 1e-15, poses to 2e-6 m at relative cost
  tolerance 1e-12; ``tests/test_g2o_backend.py``).
"""
from __future__ import annotations

from importlib import metadata

import numpy as np

from rbench.robust import gnc
from rbench.robust.mapping import map_kernel
from rbench.solve.backend import Backend, BaseProblem
from rbench.solve.interface import (NATIVE, OUTER_LOOP, Availability, Capabilities, Job,
                                    SolveResult, Support)

INSTALL_HINT = "g2opy is not installed: pip install -e .[g2o]"
#: GNC: zero-weight edges leave the optimization (level 1) rather than staying in the
#: normal equations with a zero information block; 4-8x faster, same iterates
#: (:func:`.graph.set_weights`).
PRUNE = True

CAPABILITIES = Capabilities(
    strategies={"irls": Support(NATIVE),
                **{s: Support(OUTER_LOOP)
                   for s in ("gnc", "adaptive-barron", "gnc-barron", "*")}},
    kernel=lambda k: map_kernel(k, "g2o"), residuals=("g2o",), options={"residual": "g2o"},
    refusals={"residual": "g2o minimises its own residual (residual='g2o': plain SE(2) "
                          "coordinates, SE(3) translation + quaternion vector part); for "
                          "rbench's Log residual use numpy, gtsam or ceres",
              "step_tol": "g2o has no step_tol: its optimizer exposes no step-size test "
                          "(rel_cost_tol is its gain threshold)",
              "linear_solver": "g2o has no linear_solver option in rbench: it runs Eigen "
                               "SimplicialLLT (AMD block ordering)"})


class G2oAdapter(Backend):
    """``--adapter g2o``."""

    name = "g2o"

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

    def capabilities(self) -> Capabilities:
        return CAPABILITIES

    def problem(self, job: Job) -> "G2oProblem":
        return G2oProblem(job)


class G2oProblem(BaseProblem):
    """The job's graph as a g2o ``SparseOptimizer`` (:mod:`.graph`), built once: g2o's own
    robust kernels (IRLS), and for rbench's outer loops g2o's solve with the information
    scaled by fixed weights."""

    def __init__(self, job: Job):
        from . import graph as G

        self.job, self.G = job, G
        o = job.options
        self.gg = G.build(job.graph, job.x0, o.algorithm)
        G.set_tolerance(self.gg, o.rel_cost_tol)
        self.max_iterations = o.max_iterations       # what a full optimize() is passed

    @property
    def extra(self) -> dict:
        """g2o's account of the solve (:func:`.graph.account`), read when it has ended."""
        acc = self.G.account(self.gg, self.max_iterations)
        return {**acc, "optimizer": "levenberg" if acc["algorithm"] == "lm" else "gauss-newton"}

    @property
    def solver_time_s(self) -> float:
        return self.gg.solver_time_s

    def x2(self, poses):
        return self.G.x2(self.job.graph, self.gg.information, poses)

    def inner(self, x_from, w, cap):
        """g2o's solve with fixed weights: what the shared outer loops drive."""
        G, gg, j = self.G, self.gg, self.job
        G.set_poses(gg, x_from)
        G.set_weights(gg, w, prune=PRUNE)
        run = G.optimize(gg, cap or self.max_iterations, j.options.rel_cost_tol,
                         j.deadline, j.t0, weights=w, on_step=j.on_step)
        return gnc.Inner(G.get_poses(gg), run.status, run.iterations, run.message, run.log)

    def native(self) -> SolveResult:
        """IRLS with g2o's kernel from the mapping (:attr:`Job.mapped`)."""
        G, gg, j = self.G, self.gg, self.job
        G.set_kernel(gg, j.robust, j.mapped.name, j.mapped.args)
        run = G.optimize(gg, self.max_iterations, j.options.rel_cost_tol, j.deadline, j.t0,
                         on_step=j.on_step)
        poses = G.get_poses(gg)
        weights = np.ones(j.graph.n_edges)
        weights[j.robust] = j.kernel.weight(np.sqrt(self.x2(poses)[j.robust]))
        return SolveResult(poses=poses, status=run.status, iterations=run.iterations,
                           solver_time_s=gg.solver_time_s, cost=float(0.5 * run.final_chi2),
                           weights=weights, message=run.message, log=tuple(run.log),
                           extra={"initial_cost": 0.5 * run.initial_chi2})

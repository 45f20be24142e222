"""The NumPy back-end behind rbench's adapter interface: the reference implementation of
every method (IRLS with any canonical kernel inside GN/LM, GNC-TLS and GNC-GM, switchable
constraints, max-mixture, and adaptive / annealed Barron: :mod:`rbench.robust.adaptive`)."""
from __future__ import annotations

import time

import numpy as np

from rbench.robust import adaptive, gnc, switchable
from rbench.solve.interface import Availability, SolveOptions, SolveResult, start_poses
from rbench.errors import ConfigError
from rbench.robust.methods import MethodSpec
from rbench.graph.model import EdgeKind, PoseGraph

from . import gtsam_lm
from .solver import LoopResult, Problem, least_squares
from .switchable import Switches



class NumpyAdapter:
    """``--adapter numpy``."""

    name = "numpy"

    def available(self) -> Availability:
        import numpy
        import scipy

        from rbench.numerics.linsolve import available_backends

        return Availability(True, "", {"numpy": numpy.__version__, "scipy": scipy.__version__,
                                       "linear_solvers": ",".join(available_backends())})

    def supports(self, method: MethodSpec) -> bool | str:
        from rbench.robust.kernels import KERNELS

        if method.kernel not in KERNELS:
            return f"unknown kernel {method.kernel!r}"
        return True

    def solve(self, graph: PoseGraph, method: MethodSpec, options: SolveOptions) -> SolveResult:
        """Solve ``graph`` with ``method``.  ``options.residual="g2o"`` minimises g2o's
        objective (g2o's error, the file-convention information; see
        :mod:`.g2o_residual`): costs, weights, kernel thresholds and GNC then all act on
        g2o's ``x^2``."""
        ok = self.supports(method)
        if ok is not True:
            raise ConfigError(str(ok))
        if np.any(graph.kind == EdgeKind.PRIOR):
            raise ConfigError(f"{graph.name or 'graph'} has prior edges (i == j), which the "
                              "NumPy engine does not linearize; the gauge is graph.fixed or "
                              "vertex 0")
        t0 = time.perf_counter()
        deadline = None if options.timeout_s is None else t0 + options.timeout_s
        x0 = start_poses(graph, options)
        prob = Problem.from_graph(graph, options.linear_solver, options.residual)
        robust = method.robust_mask(graph)
        kernel = method.make_kernel(graph.tangent_dim)
        if method.strategy in adaptive.STRATEGIES:
            res, extra = _adaptive(prob, x0, robust, kernel, method, options, deadline, t0,
                                   graph.tangent_dim)
        elif method.strategy == "gnc":
            res, extra = _gnc(prob, x0, robust, kernel, method, options, deadline, t0)
        elif method.strategy in switchable.SC_STRATEGIES:
            sw = Switches(switchable.switch_parameters(method, graph), graph.edge_i,
                          graph.edge_j)
            res = least_squares(prob, x0, None, options, deadline=deadline, t0=t0,
                                switches=sw)
            extra = {"switches": int(sw.params.edges.size)}
        elif method.strategy == switchable.MM_STRATEGY:
            w_null = switchable.mm_null_scale(method, graph)
            res = least_squares(prob, x0, _max_mixture_weigh(w_null, robust, prob.d),
                                options, deadline=deadline, t0=t0,
                                tolerance_cost=switchable.mm_tolerance_cost)
            extra = {}
        else:
            res = least_squares(prob, x0, _irls_weigh(kernel, robust), options,
                                deadline=deadline, t0=t0)
            extra = {}
        extra["linear_solver"] = prob.linear.backend
        return SolveResult(poses=res.poses, status=res.status, iterations=res.iterations,
                           solver_time_s=time.perf_counter() - t0, cost=res.cost,
                           weights=res.weights, message=res.message, log=tuple(res.log),
                           extra=extra)


def _irls_weigh(kernel, robust: np.ndarray):
    """Per-edge GTSAM-convention cost and IRLS weight: the kernel on robust edges, L2 on
    the others."""
    def weigh(x2):
        terms = 0.5 * x2.copy()
        w = np.ones_like(x2)
        if np.any(robust):
            rho = kernel.rho(x2[robust])
            terms[robust] = 0.5 * rho[0]
            w[robust] = rho[1]
        return terms, w
    return weigh


def _max_mixture_weigh(w_null: np.ndarray, robust: np.ndarray, dof: int):
    """Max-mixture (Olson & Agarwal 2012; :mod:`rbench.robust.switchable`): on robust edges the
    more likely of the inlier component and the null hypothesis, whose information scale
    is the IRLS weight (1 or w) and whose ``-2 log`` likelihood is the cost."""
    w_r = w_null[robust]

    def weigh(x2):
        terms = 0.5 * x2.copy()
        w = np.ones_like(x2)
        rho, w[robust] = switchable.mm_rho(x2[robust], w_r, dof)
        terms[robust] = 0.5 * rho
        return terms, w
    return weigh


def _fixed_weigh(w_fixed: np.ndarray):
    def weigh(x2):
        return 0.5 * w_fixed * x2, w_fixed
    return weigh


def _fixed_solve(prob: Problem, opts: SolveOptions, deadline, t0, lm=least_squares):
    """The inner solve the shared outer loops drive (:func:`rbench.robust.gnc.run`,
    :func:`rbench.robust.adaptive.run`): ``lm`` (this engine's GN/LM, or GTSAM's LM
    :func:`.gtsam_lm.least_squares`) with the weights held fixed, fresh damping every
    call."""
    def solve(x_from, w, cap):
        res = lm(prob, x_from, _fixed_weigh(w), opts, max_iterations=cap,
                 deadline=deadline, t0=t0)
        return gnc.Inner(res.poses, res.status, res.iterations, res.message, res.log)
    return solve


def _adaptive(prob: Problem, x0, robust, kernel, method: MethodSpec, opts: SolveOptions,
              deadline, t0, dof: int) -> tuple[LoopResult, dict]:
    """``adaptive-barron`` / ``gnc-barron`` through the shared outer loop
    :func:`rbench.robust.adaptive.run` (Chebrolu et al. RA-L 2021; Barron CVPR 2019)."""
    out = adaptive.run(method, float(kernel.threshold), dof, robust, x0,
                       _fixed_solve(prob, opts, deadline, t0), prob.x2)
    res = LoopResult(out.poses, out.status, out.iterations, out.cost, out.weights,
                     out.message, out.log, 0.0)
    return res, out.extra()


def _gnc(prob: Problem, x0, robust, kernel, method: MethodSpec, opts: SolveOptions,
         deadline, t0) -> tuple[LoopResult, dict]:
    """GNC through the shared outer loop :func:`rbench.robust.gnc.run` (schedules, stopping and
    the measurements behind them are documented there); the inner solve is
    :func:`_fixed_solve`: for the ``gtsam`` schedule GTSAM's LM (:mod:`.gtsam_lm`, whatever
    ``opts.algorithm`` says, as ``GncLMOptimizer`` always runs LM), else this engine's."""
    lm = gtsam_lm.least_squares if method.gnc_schedule == "gtsam" else least_squares
    solve = _fixed_solve(prob, opts, deadline, t0, lm)
    loss = "tls" if method.kernel == "tls" else "gm"
    out = gnc.run(loss, float(kernel.threshold) ** 2, robust, x0, solve, prob.x2, method)
    res = LoopResult(out.poses, out.status, out.iterations, out.cost, out.weights,
                     out.message, out.log, 0.0)
    return res, {"gnc_outer_iterations": out.outer_iterations, "gnc_mu_final": out.mu}

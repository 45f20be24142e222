"""The NumPy back-end behind rbench's adapter interface: the reference implementation of
every method (IRLS with any canonical kernel inside GN/LM, GNC-TLS and GNC-GM)."""
from __future__ import annotations

import time

import numpy as np

from rbench import gnc
from rbench.adapter import Availability, SolveOptions, SolveResult, Status
from rbench.errors import ConfigError
from rbench.methods import MethodSpec
from rbench.model import EdgeKind, PoseGraph

from .solver import LoopResult, Problem, least_squares



class NumpyAdapter:
    """``--adapter numpy``."""

    name = "numpy"

    def available(self) -> Availability:
        import numpy
        import scipy

        from .linsolve import available_backends

        return Availability(True, "", {"numpy": numpy.__version__, "scipy": scipy.__version__,
                                       "linear_solvers": ",".join(available_backends())})

    def supports(self, method: MethodSpec) -> bool | str:
        from rbench.kernels import KERNELS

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
        x0 = graph.poses
        if options.initial == "ground-truth":
            if graph.ground_truth is None:
                raise ConfigError(f"{graph.name} has no ground truth to start from")
            x0 = graph.ground_truth
        prob = Problem.from_graph(graph, options.linear_solver, options.residual)
        robust = (graph.kind == EdgeKind.LOOP) if method.robustify == "loops" \
            else np.ones(graph.n_edges, bool)
        kernel = method.make_kernel(graph.tangent_dim)
        if method.strategy == "gnc":
            res, extra = _gnc(prob, x0, robust, kernel, method, options, deadline, t0)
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


def _fixed_weigh(w_fixed: np.ndarray):
    def weigh(x2):
        return 0.5 * w_fixed * x2, w_fixed
    return weigh


def _gnc(prob: Problem, x0, robust, kernel, method: MethodSpec, opts: SolveOptions,
         deadline, t0) -> tuple[LoopResult, dict]:
    """GNC outer loop (Yang et al. 2020, Algorithm 1), mu0 from the residuals at the initial
    values as GTSAM computes it.  Schedules (``MethodSpec.gnc_schedule``):

    ``restart`` (default)
        each outer iteration runs ``gnc_inner_iterations`` LM iterations from the initial
        values under the new weights; once the weights have converged, one full LM solve
        from the last estimate polishes it.
    ``gtsam``
        GTSAM's schedule: a least-squares solve first, every inner solve run to convergence
        from the initial values (identical results to ``GncLMOptimizer``).
    ``warm``
        the inner iterations continue from the previous estimate instead (GNC-GM then
        follows the outlier-ruined early estimates into a minimum 10-100x worse in ATE).
    Measurements behind the default: :class:`rbench.methods.MethodSpec`.
    """
    loss = "tls" if method.kernel == "tls" else "gm"
    cbar2 = float(kernel.threshold) ** 2
    ones = np.ones(prob.edge_i.shape[0])
    log: list = []
    iterations = 0
    start = np.asarray(x0, float)
    schedule = method.gnc_schedule
    mu = gnc.initial_mu(loss, prob.x2(start)[robust], cbar2)
    if schedule == "gtsam" or mu is None:
        base = least_squares(prob, start, _fixed_weigh(ones), opts, deadline=deadline, t0=t0)
        iterations += base.iterations
        log += base.log
        if mu is None:                     # every residual already inside the threshold
            return base, {"gnc_outer_iterations": 0, "gnc_mu_final": None}
        X = base.poses
    else:
        X = start
    w = ones.copy()
    prev_cost = np.inf
    outer = 0
    status, message = Status.MAX_ITERATIONS, f"reached {method.gnc_max_outer} GNC iterations"
    for outer in range(1, method.gnc_max_outer + 1):
        w = ones.copy()
        w[robust] = gnc.weights(loss, prob.x2(X)[robust], mu, cbar2)
        # fresh LM damping every outer iteration (measured: a carried-over lambda, or plain
        # GN, lets the estimate lag the weights and loses inliers)
        inner_from = X if schedule == "warm" else start
        cap = None if schedule == "gtsam" else method.gnc_inner_iterations
        res = least_squares(prob, inner_from, _fixed_weigh(w), opts, max_iterations=cap,
                            deadline=deadline, t0=t0, it_offset=iterations)
        iterations += res.iterations
        log += res.log
        X = res.poses
        if res.status in (Status.FAILED, Status.DIVERGED, Status.TIMEOUT):
            status, message = res.status, f"GNC inner solve: {res.message}"
            break
        cost = float(np.sum(w * prob.x2(X)))
        if gnc.converged(loss, w[robust], mu):
            status, message = Status.CONVERGED, "GNC weights converged"
            break
        if np.isfinite(prev_cost) and abs(prev_cost - cost) <= 1e-5 * max(cost, 1e-300):
            status, message = Status.CONVERGED, "GNC weighted cost converged"
            break
        prev_cost = cost
        mu = gnc.update_mu(loss, mu, method.gnc_step)
    if status is Status.CONVERGED and schedule != "gtsam":
        res = least_squares(prob, X, _fixed_weigh(w), opts, deadline=deadline, t0=t0,
                            it_offset=iterations)
        iterations += res.iterations
        log += res.log
        X = res.poses
        if res.status is Status.TIMEOUT:
            status, message = res.status, "time limit reached in the final solve"
    final_cost = float(0.5 * np.sum(w * prob.x2(X)))
    out = LoopResult(X, status, iterations, final_cost, w, message, log, 0.0)
    return out, {"gnc_outer_iterations": outer, "gnc_mu_final": mu}

"""The NumPy back-end behind rbench's adapter interface: the reference implementation of
every method.  Natively: IRLS with any canonical kernel inside GN/LM (weights recomputed at
every linearization), switchable constraints (a switch per robust edge, eliminated by a
Schur complement) and max-mixture.  Through rbench's outer loops (the solve driver,
:mod:`rbench.solve.driver`): GNC-TLS / GNC-GM with every schedule, adaptive-barron and
gnc-barron, and any plugin strategy -- each around this engine's GN/LM with fixed weights
(for the ``gtsam`` GNC schedule GTSAM's LM step for step, :mod:`.gtsam_lm`, whatever
``options.algorithm`` says, as ``GncLMOptimizer`` always runs LM).

``options.residual="g2o"`` minimises g2o's objective (g2o's error, the file-convention
information; :mod:`.g2o_residual`): costs, weights, kernel thresholds and GNC then all act
on g2o's ``x^2``."""
from __future__ import annotations

import time

import numpy as np

from rbench.errors import ConfigError
from rbench.graph.model import EdgeKind
from rbench.robust import gnc, switchable
from rbench.solve.backend import Backend, BaseProblem
from rbench.solve.interface import (NATIVE, OUTER_LOOP, Availability, Capabilities, Job,
                                    SolveResult, Support, solver_account)

from . import gtsam_lm, solver
from .solver import STEP_TOL, Problem, least_squares
from .switchable import Switches

def _options(method) -> dict:
    """The engine's own options: every knob, except the step test in the reference GNC,
    whose inner solves are GTSAM's LM (:mod:`.gtsam_lm`: GTSAM has no step test)."""
    own = {"step_tol": STEP_TOL, "residual": "log", "linear_solver": "auto"}
    if _gtsam_lm(method):
        del own["step_tol"]
    return own


def _gtsam_lm(method) -> bool:
    """Whether ``method``'s inner solves are GTSAM's LM (GNC's reference schedule)."""
    return method.strategy == "gnc" and method.gnc_schedule == "gtsam"


def _refuse(method, options) -> str | None:
    """The reference GNC's inner solves are GTSAM's LM: no Gauss-Newton there."""
    if options is not None and options.algorithm != "lm" and _gtsam_lm(method):
        return ("numpy runs the reference GNC (gnc-tls, gnc-gm) with GTSAM's LM as its inner "
                f"solve, as GncLMOptimizer; algorithm={options.algorithm!r} is refused (a "
                "variant such as gnc-tls-restart takes it)")
    return None


CAPABILITIES = Capabilities(strategies={
    **{s: Support(NATIVE) for s in ("irls", *switchable.STRATEGIES)},
    **{s: Support(OUTER_LOOP) for s in ("gnc", "adaptive-barron", "gnc-barron", "*")}},
    residuals=("log", "g2o"), options=_options, refuse=_refuse,
    refusals={"step_tol": "numpy runs the reference GNC (gnc-tls, gnc-gm) with GTSAM's LM as "
                          "its inner solve, which has no step test; leave step_tol unset "
                          "(a variant such as gnc-tls-restart takes it)"})


class NumpyAdapter(Backend):
    """``--adapter numpy``."""

    name = "numpy"

    def available(self) -> Availability:
        import numpy
        import scipy

        from rbench.numerics.linsolve import available_backends

        return Availability(True, "", {"numpy": numpy.__version__, "scipy": scipy.__version__,
                                       "linear_solvers": ",".join(available_backends())})

    def capabilities(self) -> Capabilities:
        return CAPABILITIES

    def problem(self, job: Job) -> "NumpyProblem":
        return NumpyProblem(job)


class NumpyProblem(BaseProblem):
    """One graph prepared for this engine (:class:`.solver.Problem`) and the job's
    solves on it."""

    def __init__(self, job: Job):
        g = job.graph
        if np.any(g.kind == EdgeKind.PRIOR):
            raise ConfigError(f"{g.name or 'graph'} has prior edges (i == j), which the "
                              "NumPy engine does not linearize; the gauge is graph.fixed or "
                              "vertex 0")
        self.job = job
        o = job.options
        self.prob = Problem.from_graph(g, o.linear_solver, o.residual)
        self._engine = gtsam_lm if _gtsam_lm(job.method) else solver
        self._lm = self._engine.least_squares
        self.x2 = self.prob.x2

    @property
    def extra(self) -> dict:
        """The engine's account (:func:`~rbench.solve.interface.solver_account`): what its
        LM reads of the options, the residual and linear solver its problem was built
        with."""
        return solver_account(**self._engine.account(self.job.options),
                              residual=self.prob.residual,
                              linear_solver=self.prob.linear.backend)

    @property
    def solver_time_s(self) -> float:
        return time.perf_counter() - self.job.t0

    def inner(self, x_from, w, cap):
        """This engine's LM (or GTSAM's, :attr:`_lm`) with the weights held fixed, fresh
        damping every call: what the outer loops drive."""
        j = self.job
        res = self._lm(self.prob, x_from, _fixed_weigh(w), j.options, max_iterations=cap,
                       deadline=j.deadline, t0=j.t0, on_step=j.on_step)
        return gnc.Inner(res.poses, res.status, res.iterations, res.message, res.log)

    def native(self) -> SolveResult:
        """IRLS with the canonical kernel, switchable constraints or max-mixture."""
        j = self.job
        s, kw = j.method.strategy, dict(deadline=j.deadline, t0=j.t0, on_step=j.on_step)
        extra = {}
        if s in switchable.SC_STRATEGIES:
            sw = Switches(j.mapped, j.graph.edge_i, j.graph.edge_j)
            res = least_squares(self.prob, j.x0, None, j.options, switches=sw, **kw)
            extra = {"switches": int(sw.params.edges.size)}
        elif s == switchable.MM_STRATEGY:
            res = least_squares(self.prob, j.x0, _max_mixture_weigh(j.mapped, j.robust,
                                                                    self.prob.d),
                                j.options, tolerance_cost=switchable.mm_tolerance_cost, **kw)
        else:
            res = least_squares(self.prob, j.x0, _irls_weigh(j.kernel, j.robust), j.options,
                                **kw)
        return SolveResult(poses=res.poses, status=res.status, iterations=res.iterations,
                           solver_time_s=self.solver_time_s, cost=res.cost,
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

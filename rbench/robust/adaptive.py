r"""Adaptive kernels: Barron's general loss with its shape α chosen from the residuals
(Chebrolu, Läbe, Vysotska, Behley, Stachniss, "Adaptive Robust Kernels for Non-Linear Least
Squares Problems", RA-L 2021), and graduated non-convexity over Barron's α as a
continuation path (Barron, "A General and Adaptive Robust Loss Function", CVPR 2019, sec. 3:
annealing α from 2 towards the robust end is the GNC path Barron describes).

Both are outer loops around an adapter's inner weighted least-squares solve -- the same
``solve(x_from, weights, cap)`` / ``x2(poses)`` interface as :func:`rbench.robust.gnc.run`, so one
implementation drives the NumPy engine, g2o and Ceres.

Notation: ``x`` the whitened residual norm of an edge (σ units), ``c`` Barron's scale in σ
units (the method's threshold; default 1σ, at which α = 2 is exactly the unit Gaussian the
whitened inlier residuals follow), ``u = x/c``.

Barron's loss (the paper's eq. 1, with its limits at α = 2, 0, −∞)::

    ρ(u, α) = |α−2|/α · ((u²/|α−2| + 1)^(α/2) − 1)

rbench's canonical ``barron`` kernel is the same loss: its ½-convention cost is
``c²·ρ(x/c, α)`` and its IRLS weight ``((x/c)²/|α−2| + 1)^(α/2−1)``; the weights used here
*are* that kernel's (:func:`weights`), never a second formula.

Adaptive α (Chebrolu et al. sec. III)
    ``exp(−ρ)`` is a probability density only for α ≥ 0 on an infinite domain; the paper
    truncates it to ``|u| ≤ τ`` so that every α ∈ [α_min, 2] (the paper's range, α_min = −10)
    has a normalisation ``Z(α) = ∫_{|u|≤τ} exp(−ρ(u, α)) du``, computed numerically, and
    chooses α by minimising the negative log-likelihood of the current residuals

    .. math:: Λ(α) = Σ_i ρ(u_i, α) + N \log Z(α)

    (the paper's eq. 12b; residuals beyond τ keep their ρ, as the paper evaluates them).  The
    paper's residual is a scalar.  An edge's residual is d-dimensional (3 for SE(2), 6 for
    SE(3)), so rbench uses the radially symmetric density ``∝ exp(−ρ(|r|/c, α))`` on the
    ball ``|r| ≤ τc`` of R^d, whose normalisation is ``Z_d(α) ∝ ∫_0^τ u^(d−1) exp(−ρ(u, α))
    du`` (d = 1 is the paper's ``Z``).  Only then are Gaussian d-dimensional residuals
    α = 2: with the paper's scalar density their norms would look heavy-tailed.  α is found
    on a grid (:data:`ALPHA_STEP`) as one NumPy broadcast, edges × grid, instead of the
    paper's Newton iteration; ``Z_d`` on the grid is computed once per (d, τ, α_min) by
    Gauss-Legendre quadrature.  Each outer iteration: estimate α from the residuals,
    weights at that α, ``gnc_inner_iterations`` steps of the weighted solve (1 is the paper's
    alternation), until α and the weights stop changing.

GNC over α
    Least squares (α = 2), then α = 1 (Charbonnier / pseudo-Huber: the most robust convex
    member, GNC's convex surrogate), then ``steps`` equal steps from 1 to α_target
    (:func:`gnc_path`); at each α the weights are recomputed from the warm-started estimate
    and the weighted solve run to convergence, again until the weights settle (at most
    :data:`ROUNDS_PER_STEP` rounds, the last step until convergence).  An alternative to
    GNC's μ path (:mod:`rbench.robust.gnc`): the same convex start, the end Barron's loss at
    α_target (−10 by default, Welsch-like redescending).
"""
from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np

from rbench.robust import gnc
from rbench.errors import ConfigError
from rbench.robust.status import IterationRecord, Status

#: method names (strategies of :class:`rbench.robust.methods.MethodSpec`, which takes them from here)
STRATEGIES = ("adaptive-barron", "gnc-barron")
ADAPTIVE, GNC_BARRON = STRATEGIES
#: each strategy's parameters (``MethodSpec.params``) and their defaults
DEFAULTS = {ADAPTIVE: {"alpha_min": -10.0, "tau": 10.0},
            GNC_BARRON: {"alpha": -10.0, "steps": 6.0}}
#: the :class:`~rbench.robust.methods.MethodSpec` fields each strategy's loop reads (a
#: result's account, :func:`settings`; another given is refused): gnc-barron runs each
#: step's solve to convergence, so it has no inner-iteration count
FIELDS = {ADAPTIVE: ("gnc_max_outer", "gnc_inner_iterations"), GNC_BARRON: ("gnc_max_outer",)}
#: Barron's scale c in σ units when the method gives no threshold: 1σ, the scale at which
#: α = 2 is the unit Gaussian whitened inliers follow (and rbench's ``barron`` default);
#: docs/methods.md "Adaptive kernels" says when a larger c is the better choice
DEFAULT_C = 1.0
ALPHA_MAX = 2.0
ALPHA_STEP = 0.05          # grid spacing of the α search
ALPHA_FLOOR = -100.0       # most negative α_min / α_target accepted
WEIGHT_TOL = 1e-2          # max |Δw| between rounds that counts as settled
ROUNDS_PER_STEP = 3        # GNC over α: re-weightings per intermediate step
QUAD_NODES = 64            # Gauss-Legendre nodes per unit of u in Z_d


# ------------------------------------------------------------------------------ the loss
def rho(u2: np.ndarray, alpha) -> np.ndarray:
    """Barron's ρ(u, α) of squared scaled residuals ``u2 = (x/c)²``, broadcasting ``u2``
    against ``alpha`` (so ``rho(u2[None, :], grid[:, None])`` is grid × edges).  α = 2 and
    α = 0 are the paper's limits (u²/2, log(u²/2 + 1)); α = −∞ is 1 − exp(−u²/2)."""
    u2 = np.asarray(u2, float)
    a = np.asarray(alpha, float)
    two, zero, minf = a == 2.0, a == 0.0, np.isneginf(a)
    safe = np.where(two | zero | minf, 1.0, a)
    d = np.abs(safe - 2.0)
    with np.errstate(over="ignore"):
        general = d / safe * np.expm1(0.5 * safe * np.log1p(u2 / d))
    out = np.where(two, 0.5 * u2, general)
    out = np.where(zero, np.log1p(0.5 * u2), out)
    return np.where(minf, -np.expm1(-0.5 * u2), out)


def alpha_grid(alpha_min: float) -> np.ndarray:
    """The α values searched: α_min … 2 in steps of :data:`ALPHA_STEP` (both ends in)."""
    n = int(math.ceil((ALPHA_MAX - alpha_min) / ALPHA_STEP - 1e-9))
    return np.round(np.linspace(alpha_min, ALPHA_MAX, n + 1), 12)


@functools.lru_cache(maxsize=32)
def _log_z_cached(dof: int, tau: float, alphas: tuple) -> np.ndarray:
    nodes, wts = np.polynomial.legendre.leggauss(QUAD_NODES)
    pieces = max(1, int(math.ceil(tau)))           # one panel per unit of u
    edges = np.linspace(0.0, tau, pieces + 1)
    half = 0.5 * np.diff(edges)
    u = (edges[:-1, None] + half[:, None] * (nodes[None, :] + 1.0)).ravel()
    w = (half[:, None] * wts[None, :]).ravel()
    a = np.asarray(alphas)[:, None]
    f = u[None, :] ** (dof - 1) * np.exp(-rho(u[None, :] ** 2, a))
    return np.log(2.0 if dof == 1 else 1.0) + np.log(f @ w)


def log_z(alpha, dof: int, tau: float) -> np.ndarray:
    """``log Z_d(α)`` of the truncated density (module doc): ``Z_1 = ∫_{−τ}^{τ} exp(−ρ)``
    (the paper's), ``Z_d = ∫_0^τ u^(d−1) exp(−ρ) du`` for d > 1 (the surface of the unit
    sphere, constant in α, left out)."""
    a = np.atleast_1d(np.asarray(alpha, float))
    return _log_z_cached(int(dof), float(tau), tuple(a.tolist()))


def negative_log_likelihood(x: np.ndarray, c: float, alphas: np.ndarray, dof: int,
                            tau: float) -> np.ndarray:
    """Λ(α) for every α of ``alphas`` (Chebrolu et al. eq. 12b, module doc): one broadcast
    over grid × residuals."""
    u2 = (np.asarray(x, float) / c) ** 2
    return rho(u2[None, :], alphas[:, None]).sum(axis=1) + u2.size * log_z(alphas, dof, tau)


def estimate_alpha(x: np.ndarray, c: float = 1.0, dof: int = 1, alpha_min: float = -10.0,
                   tau: float = 10.0) -> float:
    """The α ∈ [α_min, 2] (grid :func:`alpha_grid`) of least negative log-likelihood of the
    residual norms ``x`` (σ units) at scale ``c``; 2 (least squares) when ``x`` is empty."""
    x = np.asarray(x, float)
    if x.size == 0:
        return ALPHA_MAX
    grid = alpha_grid(alpha_min)
    return float(grid[int(np.argmin(negative_log_likelihood(x, c, grid, dof, tau)))])


def weights(x: np.ndarray, alpha: float, c: float) -> np.ndarray:
    """IRLS weights at shape α: rbench's canonical ``barron`` kernel's ``w(x)``."""
    from rbench.robust.kernels import make_kernel

    return make_kernel("barron", c, alpha=alpha).weight(x)


# ------------------------------------------------------------------------------ parameters
def parameters(method) -> dict[str, float]:
    """The method's parameters with defaults filled in (:data:`DEFAULTS`)."""
    return {**DEFAULTS[method.strategy], **dict(method.params)}


def check(method) -> None:
    """ConfigError unless ``method`` (an adaptive :class:`rbench.robust.methods.MethodSpec`) has
    valid parameters."""
    want = DEFAULTS[method.strategy]
    bad = sorted(set(dict(method.params)) - set(want))
    if bad:
        raise ConfigError(f"{method.strategy} takes the parameters {', '.join(want)}, not "
                          f"{', '.join(map(repr, bad))}")
    p = parameters(method)
    low = "alpha_min" if method.strategy == ADAPTIVE else "alpha"
    a = p[low]
    if not (math.isfinite(a) and ALPHA_FLOOR <= a < ALPHA_MAX):
        raise ConfigError(f"{method.strategy}: {low} must be a finite number in "
                          f"[{ALPHA_FLOOR:g}, 2), got {a!r}")
    if method.strategy == ADAPTIVE and not (math.isfinite(p["tau"]) and 1.0 <= p["tau"]
                                            <= 1e3):
        raise ConfigError(f"adaptive-barron: tau (the truncation, in units of c) must lie in "
                          f"[1, 1000], got {p['tau']!r}")
    if method.strategy == GNC_BARRON:
        s = p["steps"]
        if not (s == int(s) and 1 <= s <= 1000):
            raise ConfigError(f"gnc-barron: steps must be an integer in [1, 1000], got {s!r}")
    if method.gnc_max_outer < 1 or method.gnc_inner_iterations < 1:
        raise ConfigError("gnc_max_outer and gnc_inner_iterations must be >= 1")


# ------------------------------------------------------------------------------ outer loop
@dataclasses.dataclass(frozen=True)
class AlphaIterationRecord(IterationRecord):
    """An :class:`rbench.robust.status.IterationRecord` with the α the weights of that inner
    iteration were computed at (the ``alpha`` column of ``iterations.csv``)."""

    alpha: float = math.nan


@dataclasses.dataclass
class Result(gnc.Result):
    """Outcome of :func:`run`: :class:`rbench.robust.gnc.Result` (``mu`` None: no μ here) plus the
    α of every outer iteration (``alphas``) and the last one (:attr:`alpha`)."""

    alphas: list = dataclasses.field(default_factory=list)

    @property
    def alpha(self) -> float:
        return self.alphas[-1] if self.alphas else ALPHA_MAX

    def extra(self) -> dict:
        """Record fields: ``alpha_final``, ``alpha_path`` (the α per outer iteration, as
        text: records keep scalars), ``adaptive_outer_iterations``."""
        return {"alpha_final": self.alpha, "adaptive_outer_iterations": self.outer_iterations,
                "alpha_path": " ".join(f"{a:g}" for a in self.alphas)}


def settings(method) -> dict:
    """The loop's account of what it runs for ``method`` (:data:`FIELDS`)."""
    return {f: getattr(method, f) for f in FIELDS[method.strategy]}


def gnc_path(target: float, steps: int) -> np.ndarray:
    """gnc-barron's α path: least squares (α = 2), then α = 1 -- the most robust convex
    member of the family (Charbonnier / pseudo-Huber), GNC's convex surrogate -- then
    ``steps`` equal steps from 1 down to ``target`` (a target above 1: straight from 2)."""
    if target >= 1.0:
        return np.linspace(2.0, target, steps + 1)
    return np.concatenate([[2.0], np.linspace(1.0, target, steps + 1)])


class _Schedule:
    """Which α each outer iteration uses: ``adaptive-barron`` estimates it from the
    residuals every time (always final); ``gnc-barron`` walks its path, moving on once the
    weights settle or after :data:`ROUNDS_PER_STEP` rounds, final only at the last step."""

    def __init__(self, method, c: float, dof: int):
        p = parameters(method)
        self.adaptive = method.strategy == ADAPTIVE
        self.c, self.dof, self.p = c, dof, p
        steps = 0 if self.adaptive else int(p["steps"])
        self.path = np.array([2.0]) if self.adaptive else gnc_path(p["alpha"], steps)
        self.k = self.rounds = 0

    def alpha(self, x: np.ndarray) -> tuple[float, bool]:
        """``(α, final)`` for residual norms ``x`` of the robustified edges."""
        if self.adaptive:
            return estimate_alpha(x, self.c, self.dof, self.p["alpha_min"], self.p["tau"]), True
        return float(self.path[self.k]), self.k == self.path.size - 1

    def advance(self, settled: bool) -> bool:
        """GNC over α: next step if this one has settled or used its rounds."""
        self.rounds += 1
        if self.adaptive or self.k == self.path.size - 1:
            return False
        if settled or self.rounds >= ROUNDS_PER_STEP:
            self.k, self.rounds = self.k + 1, 0
            return True
        return False


def run(method, c: float, dof: int, robust: np.ndarray, x0: np.ndarray, solve, x2) -> Result:
    """The outer loop of ``adaptive-barron`` / ``gnc-barron`` (module doc) around an
    adapter's inner weighted solve (``solve`` and ``x2`` as for :func:`rbench.robust.gnc.run`).

    Each outer iteration: α for the current residuals of the robustified edges, their
    Barron weights at α (1 on the others), and the weighted solve warm-started from the
    current estimate: ``method.gnc_inner_iterations`` iterations for ``adaptive-barron``
    (the paper alternates α estimation and the weighted step), to convergence for
    ``gnc-barron`` (a continuation step must reach its minimum before the next, more
    non-convex one: least squares first of all, whose weights are trivially settled).  Stops once α is final and
    unchanged and the weights move by at most :data:`WEIGHT_TOL`, after
    ``method.gnc_max_outer`` outer iterations, or when an inner solve fails, diverges or
    times out (its status is returned)."""
    robust = np.asarray(robust, bool)
    X = np.asarray(x0, float)
    sched = _Schedule(method, c, dof)
    cap = method.gnc_inner_iterations if sched.adaptive else None
    log: list = []
    alphas: list = []
    iterations = 0
    w = np.ones(robust.shape[0])
    status, message = Status.MAX_ITERATIONS, f"reached {method.gnc_max_outer} outer iterations"
    outer = 0
    for outer in range(1, method.gnc_max_outer + 1):
        x = np.sqrt(x2(X)[robust])
        alpha, final = sched.alpha(x)
        w_new = np.ones_like(w)
        w_new[robust] = weights(x, alpha, c)
        if alphas:
            settled = alphas[-1] == alpha and \
                float(np.max(np.abs(w_new - w), initial=0.0)) <= WEIGHT_TOL
            if settled and final:
                status, message = Status.CONVERGED, \
                    f"alpha and weights converged (alpha = {alpha:g})"
                outer -= 1
                break
            if sched.advance(settled):
                alpha, final = sched.alpha(x)
                w_new[robust] = weights(x, alpha, c)
        w = w_new
        alphas.append(alpha)
        res = solve(X, w, cap)
        log += [AlphaIterationRecord(**{**dataclasses.asdict(r),
                                        "iteration": r.iteration + iterations}, alpha=alpha)
                for r in res.log]
        iterations += res.iterations
        X = res.poses
        if res.status in (Status.FAILED, Status.DIVERGED, Status.TIMEOUT):
            status, message = res.status, f"inner solve: {res.message}"
            break
    cost = float(np.sum(np.where(robust, c * c * rho(x2(X) / (c * c),
                                                     alphas[-1] if alphas else 2.0),
                                 0.5 * x2(X))))
    return Result(X, status, iterations, cost, w, message, log, outer, None, alphas=alphas)

r"""Switchable constraints and max-mixture: the methods' parameters, defined once for every
back-end (NumPy only; no back-end imports).

Switchable constraints (Sünderhauf & Protzel, "Switchable Constraints for Robust Pose Graph
SLAM", IROS 2012)
    Every robustified edge e gets a switch variable s_e, optimised jointly with the poses:

    .. math:: \sum_e \tfrac12 \Psi(s_e)^2 x_e^2 + \tfrac12 (\gamma_e - s_e)^2 / \Xi_e

    with x_e the edge's whitened residual norm (σ units), Ψ the switch function and a prior
    γ with variance Ξ (the paper's ``‖γ − s‖²_Ξ``).  Ψ and its domain follow Vertigo
    (OpenSLAM-org/openslam_vertigo, the authors' code):

    * ``sc`` -- linear, Ψ(s) = s, s clipped to [0, 1] after every update
      (``VertexSwitchLinear::oplus``, ``SwitchVariableLinear::retract``), γ = 1, s₀ = 1, Ξ = 1
      (``generateDataset.py --switchCov``, default 1);
    * ``sc-sigmoid`` -- Ψ(s) = 1/(1 + e⁻ˢ), s clipped to [−10, 10], γ = s₀ = 10, Ξ = 20²
      (``SwitchVariableSigmoid``, ``robustISAM2.cpp``).  Vertigo's GTSAM factor omits
      Ψ′ = Ψ(1 − Ψ) from the switch's Jacobian (commented out there); rbench uses the
      exact derivative.

    Parameters: the paper's Ξ (``params={"xi": Ξ}``, the prior's variance: σ_s = √Ξ), or
    (linear switch) a threshold k in σ units, Ξ = 1/k².  What k means: the linear switch
    that minimises the cost at a given x is s* = 1/(1 + Ξ x²), which is ½ at x = k = 1/√Ξ --
    the residual at which the edge counts as an outlier (weight < ½).  ``probability`` p
    gives k = √χ²_d(p).  The sigmoid has no such closed form (its switch saturates), so
    ``sc-sigmoid`` takes Ξ only.  Without either: the file's switch priors (Vertigo's ``EDGE_SWITCH_PRIOR``
    and ``VERTEX_SWITCH``, :class:`rbench.graph.io.vertigo.VertigoEdges`) on its switchable edges,
    Vertigo's defaults elsewhere.  The method's weights are Ψ(s_e).

Max-mixture (Olson & Agarwal, "Inference on networks of mixtures for robust robot
mapping", RSS 2012 / IJRR 2013)
    Every robustified edge is a mixture of the inlier component N(0, Ω⁻¹) and a null
    hypothesis N(0, (wΩ)⁻¹), with the sum replaced by the max: at each linearization the
    component with the larger likelihood, normalisation included, is used with its
    information.  In the cost of the inlier component's scale (equal mixture weights, as in
    Vertigo's ``EdgeSE2MaxMixture`` and ``BetweenFactorMaxMix``)

    .. math:: -2\log\max_c p_c \;\hat=\; \min(x^2,\; w x^2 - d\ln w)

    so the null hypothesis wins when x² > c = −d ln w / (1 − w) (d the edge dimension), and
    the edge then enters with information wΩ.  Vertigo's g2o edge compares ``exp(−x²)``
    instead of ``exp(−x²/2)`` (its crossover is c/2) and scales the Jacobian by w on top
    of the information; rbench follows the paper (and Vertigo's GTSAM factor).

    Parameters: the paper's w (``params={"w": w}``; default 1e-11, Vertigo's
    ``--maxmixScale``, or the file's per-edge w of ``EDGE_SE2_MAXMIX``), or a threshold k
    in σ units, the crossover: w solves k² = −d ln w / (1 − w).  The method's weights are
    the chosen component's information scale, 1 (inlier) or w (null hypothesis); w < ½ is
    required so that the detection rule (weight < ½) is exactly the component choice.

    Stopping rule.  The relative-cost test (``rel_cost_tol``: stop when an accepted step
    decreases the cost by less than ``rel_cost_tol`` times the cost) compares the decrease
    with the cost *without the components' constants*, ``Σ ½ w_c x²`` (w_c = 1 or w, the
    chosen component's scale; :func:`mm_tolerance_cost`), not with the full cost, which
    adds ``½ d ln(1/w)`` (38 at w = 1e-11, d = 3) per rejected edge.  Why: at a fixed
    component choice max-mixture *is* weighted least squares with that cost, and the test
    should mean what it means for every other method; the constants are not a scale of
    the residuals but a level that ``−2 log`` fixes only up to an additive constant (the
    inlier component's own normalisation is already dropped, and Vertigo's choice differs),
    and they dominate the total (98 % on Vertigo's manhattan_switchable_100), which made
    the test stop about 50× too early.  The cost itself is continuous across a component
    change (``min`` of two branches that meet at the crossover), so the decrease needs no
    correction.  The NumPy engine and the Ceres helper (an iteration callback in place of
    Ceres' own ``function_tolerance``) apply this rule.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy import optimize

from rbench.errors import ConfigError
from rbench.numerics import chi2

#: method name -> strategy of :class:`rbench.robust.methods.MethodSpec`
SC_STRATEGIES = ("sc", "sc-sigmoid")
MM_STRATEGY = "max-mixture"
STRATEGIES = SC_STRATEGIES + (MM_STRATEGY,)
#: each strategy's parameter in the paper's units
PARAM = {"sc": "xi", "sc-sigmoid": "xi", MM_STRATEGY: "w"}


@dataclasses.dataclass(frozen=True)
class SwitchFunction:
    """Ψ, its domain and Vertigo's defaults."""

    name: str
    lower: float
    upper: float
    prior: float        # γ
    initial: float      # s₀
    xi: float           # Ξ, the prior's variance

    def __call__(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(Ψ(s), Ψ′(s))``."""
        if self.name == "linear":
            return s, np.ones_like(s)
        p = 1.0 / (1.0 + np.exp(-s))
        return p, p * (1.0 - p)


SWITCH_FUNCTIONS = {
    "sc": SwitchFunction("linear", 0.0, 1.0, 1.0, 1.0, 1.0),
    "sc-sigmoid": SwitchFunction("sigmoid", -10.0, 10.0, 10.0, 10.0, 400.0),
}
MM_DEFAULT_W = 1e-11


@dataclasses.dataclass(frozen=True)
class SwitchParams:
    """Per robustified edge (``edges``, graph edge indices): the switch's start value,
    prior γ and prior information 1/Ξ, and the switch function."""

    edges: np.ndarray
    initial: np.ndarray
    prior: np.ndarray
    information: np.ndarray
    function: SwitchFunction


def _threshold(method, dof: int) -> float | None:
    """The method's threshold k in σ units (given, or from its probability), or None."""
    if method.threshold is not None:
        return float(method.threshold)
    if method.probability is not None:
        return math.sqrt(float(chi2.ppf(method.probability, dof)))
    return None


def check(method) -> None:
    """ConfigError unless ``method`` (an SC or MM :class:`rbench.robust.methods.MethodSpec`) has
    valid parameters."""
    params = dict(method.params)
    want = PARAM[method.strategy]
    bad = sorted(set(params) - {want})
    if bad:
        raise ConfigError(f"{method.strategy} takes the parameter {want!r}, not "
                          f"{', '.join(map(repr, bad))}")
    if want in params and (method.threshold is not None or method.probability is not None):
        raise ConfigError(f"{method.strategy}: give {want} or a threshold / probability, "
                          "not both")
    if method.strategy == "sc-sigmoid" and (method.threshold is not None
                                            or method.probability is not None):
        raise ConfigError("sc-sigmoid has no threshold in sigma units (its switch has no "
                          "closed-form optimum); give xi, the switch prior's variance")
    v = params.get(want)
    if v is None:
        return
    if want == "xi" and not (math.isfinite(v) and v > 0):
        raise ConfigError(f"{method.strategy}: xi (the switch prior's variance) must be a "
                          f"finite positive number, got {v!r}")
    if want == "w" and not 0.0 < v < 0.5:
        raise ConfigError(f"max-mixture: w (the null hypothesis's information scale) must "
                          f"lie in (0, 0.5), got {v!r}")


def switch_parameters(method, graph) -> SwitchParams:
    """The switches of ``method`` (``sc`` / ``sc-sigmoid``) on ``graph``'s robustified
    edges (module doc: the method's Ξ, else the file's, else Vertigo's defaults)."""
    fn = SWITCH_FUNCTIONS[method.strategy]
    edges = np.flatnonzero(method.robust_mask(graph))
    k = _threshold(method, graph.tangent_dim)
    xi = dict(method.params).get("xi", None if k is None else 1.0 / (k * k))
    per = {"switch_initial": fn.initial, "switch_prior": fn.prior,
           "switch_information": 1.0 / (fn.xi if xi is None else xi)}
    v = graph.meta.get("vertigo")
    if v is not None and fn.name == "linear":   # Vertigo's files hold linear switches
        file_vals = v.take("switchable", graph.n_edges, per)
        per = {n: a[edges] for n, a in file_vals.items()}
        if xi is not None:
            per["switch_information"][:] = 1.0 / xi
    else:
        per = {n: np.full(edges.size, val) for n, val in per.items()}
    init = np.clip(per["switch_initial"], fn.lower, fn.upper)
    return SwitchParams(edges, init, per["switch_prior"], per["switch_information"], fn)


def mm_crossover(w: np.ndarray | float, dof: int) -> np.ndarray:
    """x² above which max-mixture's null hypothesis (information scale w) is the more
    likely component: ``−d ln w / (1 − w)``."""
    w = np.asarray(w, float)
    return -dof * np.log(w) / (1.0 - w)


def mm_w_for_threshold(k: float, dof: int) -> float:
    """The w whose crossover is the whitened residual k (σ units)."""
    if not k * k > dof * math.log(2.0) / 0.5:       # w < 0.5 <=> k² > 2 d ln 2
        raise ConfigError(f"max-mixture: a crossover threshold k = {k!r} needs w >= 0.5 for "
                          f"{dof}-dimensional edges; k must exceed "
                          f"{math.sqrt(2 * dof * math.log(2.0)):.4g}")
    f = lambda lw: float(mm_crossover(math.exp(lw), dof)) - k * k   # noqa: E731
    return math.exp(optimize.brentq(f, -745.0, math.log(0.5), xtol=1e-14, rtol=1e-15))


def mm_null_scale(method, graph) -> np.ndarray:
    """w per edge of ``graph`` (ones on edges ``method`` does not robustify are not used):
    the method's, else the file's ``EDGE_SE2_MAXMIX`` values, else 1e-11."""
    k = _threshold(method, graph.tangent_dim)
    w = dict(method.params).get("w", None if k is None else
                                mm_w_for_threshold(k, graph.tangent_dim))
    v = graph.meta.get("vertigo")
    if w is None and v is not None:
        out = v.take("max-mixture", graph.n_edges, {"null_scale": MM_DEFAULT_W})["null_scale"]
        bad = out >= 0.5
        if bad.any():
            raise ConfigError(f"max-mixture: the file's null-hypothesis scale w = "
                              f"{out[bad][0]!r} must be < 0.5 (the weight of a rejected edge)")
        return out
    return np.full(graph.n_edges, MM_DEFAULT_W if w is None else float(w))


def mm_rho(x2: np.ndarray, w: np.ndarray, dof: int) -> tuple[np.ndarray, np.ndarray]:
    """Max-mixture's ``(ρ, ρ′)`` in the s-convention of :mod:`rbench.robust.kernels` (ρ = x² for
    the inlier component, ``w x² − d ln w`` for the null hypothesis; the crossover itself
    counts as inlier, like every kernel boundary)."""
    null = x2 > mm_crossover(w, dof)
    rho = np.where(null, w * x2 - dof * np.log(w), x2)
    return rho, np.where(null, w, 1.0)


def mm_tolerance_cost(x2: np.ndarray, w: np.ndarray) -> float:
    """Max-mixture's cost without the components' constants, ``Σ ½ w x²`` over all edges
    (``w`` the per-edge information scale, 1 off the robust set): what the relative-cost
    stopping test compares a decrease with (module doc, "Stopping rule")."""
    return 0.5 * float(np.sum(w * x2))

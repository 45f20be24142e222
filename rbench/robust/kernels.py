r"""Canonical robust kernels, defined once for every back-end.

This module is rbench's single source of truth for robust kernels (NumPy/SciPy only; it
imports no back-end).  The NumPy engine evaluates these functions directly, and the
GTSAM / g2o / Ceres mapping layer translates a :class:`Kernel` into library constructors
(:mod:`rbench.robust.mapping`: what each library feeds its kernel and the mapping, each
supported pair re-checked against the installed library by ``tests/test_mapping_*.py``).

Conventions
-----------
x >= 0
    The whitened residual norm of an edge, ``x = |Σ^{-1/2} r|``, in σ units.
s = x²
    What a kernel is written in (the g2o ``chi2`` / Ceres ``s``).
s-convention
    :meth:`Kernel.rho` returns a ``(3, m)`` array: row 0 ``ρ(s)``, row 1 ``ρ′(s)``,
    row 2 ``ρ″(s)``, with L2 being ``ρ(s) = s``.  This is the g2o/Ceres scale, i.e.
    twice the GTSAM ½-convention cost of docs/kernel-conventions.md §2:
    ``ρ(s) = 2·ρ_GTSAM(√s)``.
IRLS weight
    ``w(x) = ρ′(x²)``.  This is the identity ``w_GTSAM(x) = ρ′_g2o(x²) = ρ′_Ceres(x²)``
    (docs/kernel-conventions.md §1); :meth:`Kernel.weight` derives it, never re-implements it.
½-convention cost
    :meth:`Kernel.cost` is ``½·ρ(x²)`` (GTSAM ``loss(x)``); its x-derivative is
    ``w(x)·x`` (the influence ψ).

One scaling wrapper
-------------------
Every kernel is written for a unit threshold (``ρ₁``) and the threshold enters through one
wrapper, exactly as ``scipy.optimize.least_squares`` does with ``f_scale``::

    ρ_k(s) = q·ρ₁(s/q),   ρ′_k(s) = ρ′₁(s/q),   ρ″_k(s) = ρ″₁(s/q)/q

with ``q = k²`` for thresholds in σ units and ``q = Φ`` for the one kernel whose parameter
is in squared units (DCS).  Extra parameters with units are made dimensionless before the
unit kernel sees them (Tolerant: ``β/k²``); Barron's shape α is already dimensionless.

Units of the user-facing threshold
----------------------------------
σ units (``KernelInfo.units == "sigma"``): huber, cauchy, geman-mcclure, tukey, welsch,
fair, pseudo-huber, tls, l2-deadzone, arctan, tolerant (its k; β is squared), barron (c).
Squared units (``"squared"``): dcs (Φ).  Note the library mappings that differ
(docs/kernel-conventions.md §3): g2o GemanMcClure takes ``k²``, Ceres Arctan ``k²``, Ceres
Tolerant ``(k², β)``.

Non-differentiable points
-------------------------
All boundaries are inclusive (docs/kernel-conventions.md P16): the point ``s = q`` itself belongs
to the inner branch, and every row at ``s = q`` is the inner one-sided value:

* huber at x = k: ρ″ = 0 (outer limit −1/(2k²));  w is continuous (= 1).
* tls at x = c̄: w = 1, ρ″ = 0; ``w(c̄ + ulp) = 0`` (the weight jumps).
* l2-deadzone at x = k: w = 0, ρ″ = 0 (outer limit +1/(2k²)).
* dcs at x² = Φ: ρ″ = 0 (outer limit −1/Φ); w is continuous (= 1).
* tukey at x = k: w = ρ″ = 0 from both sides (only ρ‴ jumps), so nothing to choose.

The comparison is done on ``u = s/q``; ``fl(s/q) <= 1`` holds exactly when ``s <= q``, so
``x = c̄`` is an inlier and ``nextafter(c̄, inf)`` is not.

Singular second derivatives at s = 0
------------------------------------
fair has ``ρ″₁(u) = −1/(2√u(1+√u)²)``, which → −∞ as u → 0 (ρ′ is not differentiable in s
at 0, though ``w(x)`` is smooth in x).  We evaluate it at ``u = max(u, DBL_MIN)``, a large
but finite value, so that the products solvers form (``ρ″·s``, the Hessian weight
``ρ′ + 2sρ″``) are exactly their limits (0 and 1) instead of NaN.

Examples
--------
>>> k = make_kernel("huber")                       # 95%-efficiency default, k = 1.345
>>> k.weight([0.0, 1.0, 2.69])
array([1. , 1. , 0.5])
>>> tls = make_kernel("tls", dof=3)               # default: chi2 probability 0.99
>>> round(tls.threshold, 4)
3.3682
>>> make_kernel("dcs", 2.0).rho([1.0, 4.0]).shape  # Φ = 2 (squared units)
(3, 2)
"""
from __future__ import annotations

import difflib
import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from scipy import special

from rbench.errors import ConfigError
from rbench.numerics import chi2

__all__ = [
    "KernelInfo",
    "KERNELS",
    "ALIASES",
    "Kernel",
    "make_kernel",
    "threshold_from_probability",
    "resolve_name",
]

_TINY = np.finfo(float).tiny


# ---------------------------------------------------------------------------------------
# Registry
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class KernelInfo:
    """Registry entry describing one canonical kernel.

    Attributes
    ----------
    name : str
        Canonical name, as users type it (``"geman-mcclure"``).
    units : {"sigma", "squared"}
        Units of the user-facing threshold: σ units (a bound on x) or squared units (a
        bound on s = x²).  Decides the wrapper scale q = k² or q = Φ and how
        :func:`threshold_from_probability` converts a χ² quantile.
    default : float or None
        Default threshold.  None means either "resolve from :attr:`default_probability`
        with the edge dimension" (tls) or "no default, must be given" (tolerant), or that
        the kernel has no threshold at all (l2, see :attr:`has_threshold`).
    default_reason : str
        Why that default.
    redescending : bool
        The influence ψ(x) = w(x)·x tends to 0 as x → ∞ (the classical meaning: a gross
        outlier ends with no pull; the cost is then bounded or grows sub-linearly and is
        non-convex).  For barron this depends on α (ψ → 0 iff α < 1); the registry says
        False and :attr:`Kernel.redescending` gives the per-instance answer.
    zero_weight : bool
        The weight is exactly 0 on a set of positive measure: beyond a finite x (tls,
        tukey) or inside it (l2-deadzone).  A solver may drop such edges from a step.
    extra_params : tuple of str
        Names of the required extra parameters (``("alpha",)``, ``("beta",)``).
    formula : str
        One-line weight formula w(x) for docs/help.
    paper : str
        Citation.
    default_probability : float or None
        If not None and :attr:`default` is None: the default threshold is
        ``threshold_from_probability(name, default_probability, dof)`` (tls: 0.99, the
        default of GTSAM GNC's ``setInlierCostThresholdsAtProbability``).
    has_threshold : bool
        False only for l2, which takes no threshold.
    outlier_kernel : bool
        w(0) = 1 and the weight decreases with x (every kernel except l2, l2-deadzone and
        tolerant; the latter two down-weight *small* residuals).
    extra_param_units : tuple of str
        Units of each extra parameter (``"squared"`` for tolerant β, ``"dimensionless"``
        for barron α).
    symbol : str
        Conventional symbol of the threshold (``"k"``, ``"Φ"``, ``"c̄"``, ``"c"``).
    """

    name: str
    units: str
    default: float | None
    default_reason: str
    redescending: bool
    zero_weight: bool
    extra_params: tuple[str, ...]
    formula: str
    paper: str
    default_probability: float | None = None
    has_threshold: bool = True
    outlier_kernel: bool = True
    extra_param_units: tuple[str, ...] = ()
    symbol: str = "k"


_EFF95 = "95% asymptotic efficiency at the Gaussian"

KERNELS: dict[str, KernelInfo] = {
    "l2": KernelInfo(
        "l2", "sigma", None, "L2 has no threshold", False, False, (),
        "w(x) = 1", "Gauss (least squares)", has_threshold=False, outlier_kernel=False),
    "huber": KernelInfo(
        "huber", "sigma", 1.345, _EFF95 + " (GTSAM's default too)", False, False, (),
        "w(x) = min(1, k/x)",
        "P. J. Huber, Robust Estimation of a Location Parameter, Ann. Math. Stat. 1964"),
    "cauchy": KernelInfo(
        "cauchy", "sigma", 2.3849, _EFF95 + " (GTSAM's C++ default is 0.1, P5)", True,
        False, (), "w(x) = 1/(1 + x²/k²)",
        "Black & Rangarajan, On the Unification of Line Processes, Outlier Rejection, "
        "and Robust Statistics, IJCV 1996"),
    "geman-mcclure": KernelInfo(
        "geman-mcclure", "sigma", 3.787419,
        _EFF95 + " (computed numerically: 3.78741876; GTSAM's default is 1.0, which has "
        "far lower efficiency)", True, False, (), "w(x) = k⁴/(k² + x²)²",
        "Geman & McClure, Statistical Methods for Tomographic Image Reconstruction, "
        "Bull. ISI 1987; Black & Rangarajan, IJCV 1996"),
    "tukey": KernelInfo(
        "tukey", "sigma", 4.6851, _EFF95 + " (GTSAM's default too)", True, True, (),
        "w(x) = (1 − x²/k²)² if x ≤ k, else 0",
        "Beaton & Tukey, Technometrics 1974; Black & Rangarajan, IJCV 1996"),
    "welsch": KernelInfo(
        "welsch", "sigma", 2.9846, _EFF95 + " for w = exp(−x²/k²) (GTSAM's default too)",
        True, False, (), "w(x) = exp(−x²/k²)",
        "Dennis & Welsch, Commun. Stat. 1978; Holland & Welsch 1977"),
    "fair": KernelInfo(
        "fair", "sigma", 1.3998, _EFF95 + " (GTSAM's default too)", False, False, (),
        "w(x) = 1/(1 + x/k)", "Fair, Commun. Stat. 1974; Rey, Introduction to Robust "
        "and Quasi-Robust Statistical Methods, 1983"),
    "pseudo-huber": KernelInfo(
        "pseudo-huber", "sigma", 1.287099,
        _EFF95 + " (computed numerically: 1.28709922)", False, False, (),
        "w(x) = 1/√(1 + x²/k²)",
        "Charbonnier et al., ICIP 1994; Hartley & Zisserman, Multiple View Geometry, "
        "2nd ed. 2004 (Ceres SoftLOne)"),
    "dcs": KernelInfo(
        "dcs", "squared", 1.0, "GTSAM's default Φ = 1 (Agarwal et al. recommend Φ = 1)",
        True, False, (), "w(x) = min(1, (2Φ/(Φ + x²))²)",
        "Agarwal, Tipaldi, Spinello, Stachniss, Burgard, Robust Map Optimization using "
        "Dynamic Covariance Scaling, ICRA 2013", symbol="Φ"),
    "tls": KernelInfo(
        "tls", "sigma", None,
        "c̄ = √χ²⁻¹(0.99, dof) of the edge dimension (GTSAM GNC's default)", True, True,
        (), "w(x) = 1 if x ≤ c̄, else 0 (inclusive)",
        "Yang, Antonante, Tzoumas, Carlone, Graduated Non-Convexity for Robust Spatial "
        "Perception, RA-L 2020", default_probability=0.99, symbol="c̄"),
    "l2-deadzone": KernelInfo(
        "l2-deadzone", "sigma", 1.0, "GTSAM's L2WithDeadZone default (1σ)", False, True,
        (), "w(x) = 0 if x ≤ k, else 1 − k/x",
        "GTSAM L2WithDeadZone (epsilon-insensitive loss: Vapnik, The Nature of "
        "Statistical Learning Theory, 1995)", outlier_kernel=False),
    "arctan": KernelInfo(
        "arctan", "sigma", 2.571401,
        _EFF95 + " (computed numerically: 2.57140057; no library default exists)", True,
        False, (), "w(x) = 1/(1 + x⁴/k⁴)",
        "Ceres Solver ArctanLoss (Agarwal, Mierle et al.)"),
    "tolerant": KernelInfo(
        "tolerant", "sigma", None,
        "no default: k and β define a tolerance band, which is problem-specific", False,
        False, ("beta",), "w(x) = 1/(1 + exp(−(x² − k²)/β))",
        "Ceres Solver TolerantLoss (Agarwal, Mierle et al.)", outlier_kernel=False,
        extra_param_units=("squared",)),
    "barron": KernelInfo(
        "barron", "sigma", 1.0,
        "c = 1σ: x/c is then the whitened residual itself (Barron tunes c per problem)",
        False, False, ("alpha",), "w(x) = ((x/c)²/|α−2| + 1)^(α/2 − 1)",
        "J. T. Barron, A General and Adaptive Robust Loss Function, CVPR 2019",
        extra_param_units=("dimensionless",), symbol="c"),
}
"""Canonical kernels by name (see :class:`KernelInfo`)."""

ALIASES: dict[str, str] = {
    "gm": "geman-mcclure",
    "gemanmcclure": "geman-mcclure",
    "pseudohuber": "pseudo-huber",
    "soft-l1": "pseudo-huber",
    "softlone": "pseudo-huber",
    "truncated-least-squares": "tls",
    "saturated": "tls",
    "deadzone": "l2-deadzone",
    "dead-zone": "l2-deadzone",
    "l2-with-dead-zone": "l2-deadzone",
    "l2withdeadzone": "l2-deadzone",
    "trivial": "l2",
    "gaussian": "l2",
}
"""Other spellings accepted by :func:`make_kernel` (after lower-casing, ``_``/space → ``-``)."""


def resolve_name(name: str) -> str:
    """Canonical kernel name for a user spelling, or raise :class:`ConfigError`.

    Case-insensitive; ``_`` and spaces count as ``-``; :data:`ALIASES` are accepted.
    The error message lists the known kernels and suggests close matches.
    """
    if not isinstance(name, str):
        raise ConfigError(f"kernel name must be a string, got {name!r}")
    key = name.strip().lower().replace("_", "-").replace(" ", "-")
    if key in KERNELS:
        return key
    if key in ALIASES:
        return ALIASES[key]
    close = difflib.get_close_matches(key, list(KERNELS) + list(ALIASES), n=3, cutoff=0.6)
    close = list(dict.fromkeys(ALIASES.get(c, c) for c in close))
    hint = f" Did you mean {', '.join(repr(c) for c in close)}?" if close else ""
    raise ConfigError(
        f"unknown kernel {name!r}.{hint} Known kernels: {', '.join(KERNELS)}.")


# ---------------------------------------------------------------------------------------
# Unit-threshold kernels: u = s/q >= 0 -> (3, ...) array  [ρ₁(u), ρ′₁(u), ρ″₁(u)]
# ---------------------------------------------------------------------------------------
def _out(u: np.ndarray) -> np.ndarray:
    return np.empty((3,) + u.shape)


def _l2(u, cost_only):
    out = _out(u)
    out[0] = u
    out[1] = 1.0
    out[2] = 0.0
    return out


def _huber(u, cost_only):
    # ρ₁ = u (u ≤ 1), 2√u − 1 (u > 1)
    out = _out(u)
    inner = u <= 1.0
    r = np.sqrt(np.maximum(u, 1.0))
    out[0] = np.where(inner, u, 2.0 * r - 1.0)
    if not cost_only:
        out[1] = np.where(inner, 1.0, 1.0 / r)
        out[2] = np.where(inner, 0.0, -0.5 / (r * r * r))
    return out


def _cauchy(u, cost_only):
    # ρ₁ = ln(1 + u)
    out = _out(u)
    out[0] = np.log1p(u)
    if not cost_only:
        t = 1.0 / (1.0 + u)
        out[1] = t
        out[2] = -t * t
    return out


def _geman_mcclure(u, cost_only):
    # ρ₁ = u/(1 + u)
    out = _out(u)
    t = 1.0 / (1.0 + u)
    out[0] = u * t
    if not cost_only:
        out[1] = t * t
        out[2] = -2.0 * t * t * t
    return out


def _tukey(u, cost_only):
    # ρ₁ = (1 − (1 − u)³)/3 (u ≤ 1), 1/3 (u > 1)
    out = _out(u)
    d = np.maximum(1.0 - u, 0.0)
    out[0] = (1.0 - d * d * d) / 3.0
    if not cost_only:
        out[1] = d * d
        out[2] = -2.0 * d
    return out


def _welsch(u, cost_only):
    # ρ₁ = 1 − exp(−u)
    out = _out(u)
    out[0] = -np.expm1(-u)
    if not cost_only:
        e = np.exp(-u)
        out[1] = e
        out[2] = -e
    return out


def _fair(u, cost_only):
    # ρ₁ = 2(√u − ln(1 + √u)); ρ″ singular at 0, evaluated at max(u, DBL_MIN)
    out = _out(u)
    r = np.sqrt(u)
    out[0] = 2.0 * (r - np.log1p(r))
    if not cost_only:
        t = 1.0 / (1.0 + r)
        out[1] = t
        out[2] = -0.5 * t * t / np.sqrt(np.maximum(u, _TINY))
    return out


def _pseudo_huber(u, cost_only):
    # ρ₁ = 2(√(1 + u) − 1), written without cancellation as 2u/(√(1 + u) + 1)
    out = _out(u)
    r = np.sqrt(1.0 + u)
    out[0] = 2.0 * u / (r + 1.0)
    if not cost_only:
        out[1] = 1.0 / r
        out[2] = -0.5 / (r * r * r)
    return out


def _dcs(u, cost_only):
    # ρ₁ = u (u ≤ 1), 3 − 4/(1 + u) (u > 1)     [Φ = 1]
    out = _out(u)
    inner = u <= 1.0
    t = 1.0 / (1.0 + u)
    out[0] = np.where(inner, u, 3.0 - 4.0 * t)
    if not cost_only:
        out[1] = np.where(inner, 1.0, 4.0 * t * t)
        out[2] = np.where(inner, 0.0, -8.0 * t * t * t)
    return out


def _tls(u, cost_only):
    # ρ₁ = min(u, 1), inclusive: u = 1 is an inlier
    out = _out(u)
    inner = u <= 1.0
    out[0] = np.where(inner, u, 1.0)
    if not cost_only:
        out[1] = np.where(inner, 1.0, 0.0)
        out[2] = 0.0
    return out


def _l2_deadzone(u, cost_only):
    # ρ₁ = (max(0, √u − 1))²
    out = _out(u)
    inner = u <= 1.0
    r = np.sqrt(np.maximum(u, 1.0))
    d = r - 1.0
    out[0] = d * d
    if not cost_only:
        out[1] = np.where(inner, 0.0, d / r)
        out[2] = np.where(inner, 0.0, 0.5 / (r * r * r))
    return out


def _arctan(u, cost_only):
    # ρ₁ = atan(u)
    out = _out(u)
    out[0] = np.arctan(u)
    if not cost_only:
        t = 1.0 / (1.0 + u * u)
        out[1] = t
        out[2] = -2.0 * u * t * t
    return out


def _tolerant(u, cost_only, beta):
    # b = β/k² (dimensionless).  ρ₁ = b·ln(1 + e^{(u−1)/b}) − b·ln(1 + e^{−1/b})
    out = _out(u)
    b = beta
    z = (u - 1.0) / b
    out[0] = b * (np.logaddexp(0.0, z) - np.logaddexp(0.0, -1.0 / b))
    if not cost_only:
        p = special.expit(z)
        out[1] = p
        out[2] = p * special.expit(-z) / b
    return out


def _barron(u, cost_only, alpha):
    # Barron (2019) normalised so that w(0) = 1 and ½-cost = c²·ρ_Barron(x, α, c):
    # ρ₁(u) = 2|α−2|/α·((u/|α−2| + 1)^{α/2} − 1),  ρ′₁ = (u/|α−2| + 1)^{α/2−1}.
    out = _out(u)
    a = float(alpha)
    if a == 2.0:                                   # L2
        return _l2(u, cost_only)
    if a == 0.0:                                   # ρ₁ = 2 ln(1 + u/2)
        out[0] = 2.0 * np.log1p(0.5 * u)
        if not cost_only:
            t = 1.0 / (1.0 + 0.5 * u)
            out[1] = t
            out[2] = -0.5 * t * t
        return out
    if a == -math.inf:                             # ρ₁ = 2(1 − e^{−u/2})
        out[0] = -2.0 * np.expm1(-0.5 * u)
        if not cost_only:
            e = np.exp(-0.5 * u)
            out[1] = e
            out[2] = -0.5 * e
        return out
    if a == math.inf:                              # ρ₁ = 2(e^{u/2} − 1)
        with np.errstate(over="ignore"):
            out[0] = 2.0 * np.expm1(0.5 * u)
            if not cost_only:
                e = np.exp(0.5 * u)
                out[1] = e
                out[2] = 0.5 * e
        return out
    d = abs(a - 2.0)
    lg = np.log1p(u / d)                           # ln(u/|α−2| + 1), stable for all α
    with np.errstate(over="ignore"):
        out[0] = (2.0 * d / a) * np.expm1(0.5 * a * lg)
        if not cost_only:
            out[1] = np.exp((0.5 * a - 1.0) * lg)
            # ρ″₁ = (α/2 − 1)/|α−2|·(…)^{α/2−2} = ∓½·(…)^{α/2−2}
            out[2] = math.copysign(0.5, a - 2.0) * np.exp((0.5 * a - 2.0) * lg)
    return out


_UNIT: dict[str, Callable[..., np.ndarray]] = {
    "l2": _l2,
    "huber": _huber,
    "cauchy": _cauchy,
    "geman-mcclure": _geman_mcclure,
    "tukey": _tukey,
    "welsch": _welsch,
    "fair": _fair,
    "pseudo-huber": _pseudo_huber,
    "dcs": _dcs,
    "tls": _tls,
    "l2-deadzone": _l2_deadzone,
    "arctan": _arctan,
    "tolerant": _tolerant,
    "barron": _barron,
}
assert set(_UNIT) == set(KERNELS)


def _scaled(unit: Callable[..., np.ndarray], q: float, s: np.ndarray, cost_only: bool,
            **unit_params: float) -> np.ndarray:
    """The one scaling wrapper: ``[q·ρ₁(s/q), ρ′₁(s/q), ρ″₁(s/q)/q]``."""
    out = unit(s / q, cost_only, **unit_params)
    out[0] *= q
    if cost_only:
        out[1:] = np.nan
    else:
        out[2] /= q
    return out


# ---------------------------------------------------------------------------------------
# Kernel objects
# ---------------------------------------------------------------------------------------
def _check_positive(what: str, value) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{what} must be a number, got {value!r}") from None
    if not (math.isfinite(v) and v > 0.0):
        raise ConfigError(f"{what} must be a finite positive number, got {value!r}")
    return v


@dataclass(frozen=True)
class Kernel:
    r"""A canonical robust kernel at a given threshold.

    Prefer :func:`make_kernel`, which resolves spellings, defaults and χ² probabilities.

    Parameters
    ----------
    name : str
        Canonical name (a key of :data:`KERNELS`).
    threshold : float
        The kernel's threshold in its own units (``KERNELS[name].units``): k or c̄ or c in
        σ units, Φ in squared units for dcs.  Must be finite and > 0; ignored by l2
        (use 1.0).
    params : tuple of (str, float)
        Extra parameters, exactly ``KERNELS[name].extra_params``: tolerant
        ``(("beta", β),)`` with β > 0 in squared units; barron ``(("alpha", α),)`` with
        α ∈ [−∞, ∞] (not NaN).  Stored in registry order.

    Notes
    -----
    The threshold enters only through the scaling wrapper (module docstring):
    ``ρ_k(s) = q·ρ₁(s/q)`` with q = threshold² (σ units) or q = threshold (squared units).
    """

    name: str
    threshold: float
    params: tuple[tuple[str, float], ...] = ()
    _q: float = field(init=False, repr=False, compare=False)
    _unit_params: dict = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        if self.name not in KERNELS:
            resolve_name(self.name)  # raises with suggestions
            raise ConfigError(
                f"Kernel needs a canonical name, got {self.name!r}; use make_kernel() "
                f"for other spellings")
        info = KERNELS[self.name]
        thr = _check_positive(f"{self.name} threshold", self.threshold)
        given = dict(self.params)
        if len(given) != len(self.params):
            raise ConfigError(f"{self.name}: duplicate parameters in {self.params!r}")
        unknown = set(given) - set(info.extra_params)
        missing = [p for p in info.extra_params if p not in given]
        if unknown:
            raise ConfigError(
                f"{self.name} has no parameter(s) {', '.join(sorted(unknown))}; "
                f"its extra parameters are: {', '.join(info.extra_params) or 'none'}")
        if missing:
            raise ConfigError(f"{self.name} needs parameter(s): {', '.join(missing)}")
        vals: dict[str, float] = {}
        for p in info.extra_params:
            if self.name == "barron" and p == "alpha":
                try:
                    v = float(given[p])
                except (TypeError, ValueError):
                    raise ConfigError(f"barron alpha must be a number, got {given[p]!r}") \
                        from None
                if math.isnan(v):
                    raise ConfigError("barron alpha must not be NaN")
            else:
                v = _check_positive(f"{self.name} {p}", given[p])
            vals[p] = v
        q = thr if info.units == "squared" else thr * thr
        unit_params = dict(vals)
        if self.name == "tolerant":
            unit_params["beta"] = vals["beta"] / q       # β (squared units) / k²
        object.__setattr__(self, "threshold", thr)
        object.__setattr__(self, "params", tuple((p, vals[p]) for p in info.extra_params))
        object.__setattr__(self, "_q", q)
        object.__setattr__(self, "_unit_params", unit_params)

    # -- metadata ------------------------------------------------------------------
    @property
    def info(self) -> KernelInfo:
        """The registry entry."""
        return KERNELS[self.name]

    @property
    def scale(self) -> float:
        """The wrapper scale q (= threshold² in σ units, = Φ in squared units)."""
        return self._q

    def param(self, name: str) -> float:
        """Value of an extra parameter (``"alpha"``, ``"beta"``)."""
        return dict(self.params)[name]

    @property
    def redescending(self) -> bool:
        """ψ(x) = w(x)·x → 0 as x → ∞ for this instance (barron: α < 1)."""
        if self.name == "barron":
            return self.param("alpha") < 1.0
        return self.info.redescending

    @property
    def zero_weight(self) -> bool:
        """Weight exactly 0 on a set of positive measure (tls, tukey, l2-deadzone)."""
        return self.info.zero_weight

    # -- evaluation ------------------------------------------------------------------
    def rho(self, s, cost_only: bool = False) -> np.ndarray:
        r"""Cost and derivatives in s = x², s-convention (L2: ρ(s) = s).

        Parameters
        ----------
        s : array_like of float, shape (m,)
            Squared whitened residual norms, s >= 0 (any shape is accepted).
        cost_only : bool
            If True only row 0 is computed; rows 1 and 2 are NaN.

        Returns
        -------
        ndarray, shape (3, m)
            ``[ρ(s), ρ′(s), ρ″(s)]``; ρ′(s) is the IRLS weight.  ρ(s) equals
            2 × the GTSAM ½-convention cost and the g2o ``ρ(chi2)``.

        Raises
        ------
        ValueError
            If any s is negative.
        """
        s = np.asarray(s, dtype=float)
        if np.any(s < 0.0):
            raise ValueError("rho: s = x² must be >= 0")
        return _scaled(_UNIT[self.name], self._q, s, cost_only, **self._unit_params)

    def weight(self, x) -> np.ndarray:
        """IRLS weight ``w(x) = ρ′(x²)`` of whitened norms x (σ units; even in x).

        This is GTSAM's ``weight(x)``, g2o's ``ρ′(chi2)`` and Ceres' ``ρ′(s)``.
        """
        x = np.asarray(x, dtype=float)
        return self.rho(x * x)[1]

    def cost(self, x) -> np.ndarray:
        """GTSAM ½-convention cost ``½·ρ(x²)`` (``loss(x)``; L2 gives ½x²).

        Its derivative in x is the influence ``ψ(x) = w(x)·x``.
        """
        x = np.asarray(x, dtype=float)
        return 0.5 * self.rho(x * x, cost_only=True)[0]

    def __str__(self) -> str:
        info = self.info
        if not info.has_threshold:
            return self.name
        extra = "".join(f", {p}={v:g}" for p, v in self.params)
        unit = "σ" if info.units == "sigma" else "σ²"
        return f"{self.name}({info.symbol}={self.threshold:g}{unit}{extra})"


# ---------------------------------------------------------------------------------------
# Front door
# ---------------------------------------------------------------------------------------
def _check_dof(dof) -> int:
    if isinstance(dof, bool) or not isinstance(dof, (int, np.integer)) or dof < 1:
        raise ConfigError(f"dof (edge dimension) must be a positive integer, got {dof!r}")
    return int(dof)


def threshold_from_probability(name: str, probability: float, dof: int) -> float:
    r"""Threshold at which a Gaussian residual of dimension ``dof`` is an inlier with
    probability ``probability``.

    With x² ~ χ²(dof) for an inlier: σ-unit kernels get ``k = √χ²⁻¹(p, dof)``, squared-
    unit kernels (dcs) get ``Φ = χ²⁻¹(p, dof)``.  For tls at p = 0.99 this is GTSAM GNC's
    default ``c̄ = √(2·barcSq)`` (dof 3: 3.368).

    Parameters
    ----------
    name : str
        Kernel name (aliases accepted).
    probability : float
        0 < p < 1.
    dof : int
        Edge (residual) dimension: 3 for SE(2), 6 for SE(3).

    Returns
    -------
    float
        The threshold in the kernel's units.

    Raises
    ------
    ConfigError
        Unknown kernel, l2 (no threshold), p outside (0, 1) or a bad dof.
    """
    canon = resolve_name(name)
    info = KERNELS[canon]
    if not info.has_threshold:
        raise ConfigError(f"{canon} takes no threshold, so no probability either")
    try:
        p = float(probability)
    except (TypeError, ValueError):
        raise ConfigError(f"probability must be a number, got {probability!r}") from None
    if not (0.0 < p < 1.0):
        raise ConfigError(f"probability must be in (0, 1), got {probability!r}")
    d = _check_dof(dof)
    q = float(chi2.ppf(p, d))
    return q if info.units == "squared" else math.sqrt(q)


def make_kernel(name: str, threshold: float | None = None, *,
                probability: float | None = None, dof: int | None = None,
                **params: float) -> Kernel:
    r"""Build a canonical kernel from user input.

    Parameters
    ----------
    name : str
        Kernel name, case-insensitive, ``_`` = ``-``, aliases of :data:`ALIASES` accepted.
        Known: l2, huber, cauchy, geman-mcclure, tukey, welsch, fair, pseudo-huber, dcs,
        tls, l2-deadzone, arctan, tolerant, barron.
    threshold : float, optional
        In the kernel's units (``KERNELS[name].units``: σ, or squared for dcs Φ).
        Must be > 0.  Not allowed for l2.
    probability : float, optional
        Instead of ``threshold``: χ² inlier probability 0 < p < 1, needs ``dof``
        (see :func:`threshold_from_probability`).
    dof : int, optional
        Edge dimension; needed with ``probability`` and to resolve the tls default
        (p = 0.99).  Ignored otherwise.
    **params : float
        Extra parameters: ``beta`` (tolerant, squared units), ``alpha`` (barron).

    Returns
    -------
    Kernel

    Raises
    ------
    ConfigError
        Unknown name (the message lists known kernels and close matches), both threshold
        and probability, a non-positive threshold, probability without dof, a kernel with
        no default and no threshold, missing or unknown extra parameters.

    Notes
    -----
    With neither ``threshold`` nor ``probability`` the default applies
    (``KERNELS[name].default``): the 95%-efficiency constants for the M-estimators,
    Φ = 1 for dcs, the χ² 0.99 quantile of ``dof`` for tls.
    """
    canon = resolve_name(name)
    info = KERNELS[canon]
    if threshold is not None and probability is not None:
        raise ConfigError(f"{canon}: give either threshold or probability, not both")
    if not info.has_threshold:
        if threshold is not None or probability is not None:
            raise ConfigError(f"{canon} takes no threshold")
        thr = 1.0
    elif threshold is not None:
        thr = _check_positive(f"{canon} threshold", threshold)
    elif probability is not None:
        if dof is None:
            raise ConfigError(f"{canon}: probability={probability!r} needs dof "
                              f"(the edge dimension)")
        thr = threshold_from_probability(canon, probability, dof)
    elif info.default is not None:
        thr = info.default
    elif info.default_probability is not None:
        if dof is None:
            raise ConfigError(
                f"{canon}: the default threshold is the χ² {info.default_probability} "
                f"quantile of the edge dimension; pass dof=, threshold= or probability=")
        thr = threshold_from_probability(canon, info.default_probability, dof)
    else:
        raise ConfigError(f"{canon} has no default threshold ({info.default_reason}); "
                          f"pass threshold= or probability= and dof=")
    unknown = set(params) - set(info.extra_params)
    if unknown:
        raise ConfigError(
            f"{canon} has no parameter(s) {', '.join(sorted(unknown))}; its extra "
            f"parameters are: {', '.join(info.extra_params) or 'none'}")
    return Kernel(canon, thr, tuple(params.items()))

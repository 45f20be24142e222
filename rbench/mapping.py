r"""The threshold-mapping layer: one canonical kernel, each library's constructor.

rbench states every kernel once (:mod:`rbench.kernels`: σ units, DCS's Φ squared, or a χ²
probability) and this module -- the only place that knows library units -- says what to pass
to GTSAM, g2o and Ceres so that the library's IRLS weight equals the canonical ``w(x)`` of
the whitened norm ``x``.  The facts behind every row are in
``../shared/reference/kernel-conventions.md`` (§1 what each library feeds its kernel, §3 the
verified mapping, §5 the pitfalls P1-P16); ``tests/test_mapping_*.py`` re-checks each
supported pair against the installed library, not a copy of its formula.

What each library feeds its kernel (why the arguments differ):

* GTSAM ``noiseModel.Robust`` whitens first and applies the mEstimator to x itself:
  thresholds in σ units, except ``DCS(Φ)`` (Φ compares with x², P3).  GNC
  (``GncLMOptimizer``) states its threshold as a cost ``barcSq = ½c̄²`` (P15).
* g2o applies ``ρ`` to ``e = rᵀΩr = x²``; most kernels take δ in σ units, but
  ``RobustKernelGemanMcClure`` takes δ = k² (P1), and its ``RobustKernelDCS`` has negative
  weights for x² > Φ (P2), so it is *not* the canonical DCS and is not used.
* Ceres applies ``ρ`` to ``s = ‖f‖²`` of whatever the cost function returns and never
  whitens (P10); rbench's Ceres helper returns whitened residuals, so ``s = x²``.  Arctan
  and Tolerant take their parameters on s (P11): ``ArctanLoss(k²)``,
  ``TolerantLoss(k², β)``.  Kernels Ceres lacks are LossFunctions written in rbench's
  helper (``builtin=False``), evaluated from the canonical definitions.

Examples
--------
>>> from rbench.kernels import make_kernel
>>> m = map_kernel(make_kernel("geman-mcclure", 1.5), "g2o")
>>> m.name, m.args
('RobustKernelGemanMcClure', (2.25,))
>>> map_kernel(make_kernel("dcs", 2.0), "g2o").supported
False
"""
from __future__ import annotations

import dataclasses

from .errors import ConfigError
from .kernels import KERNELS, Kernel

LIBRARIES = ("gtsam", "g2o", "ceres")


@dataclasses.dataclass(frozen=True)
class LibraryKernel:
    """One canonical kernel expressed for one library.

    Attributes
    ----------
    library : {"gtsam", "g2o", "ceres"}
    kernel : str
        Canonical kernel name.
    supported : bool
        False when the library has no exact equivalent; ``note`` says why.
    name : str
        The library's identifier: a ``gtsam.noiseModel.mEstimator`` class, a g2o
        ``RobustKernel*`` class, or a Ceres loss name as rbench's Ceres helper spells it
        (``trivial``, ``huber``, ``soft_l1``, ``cauchy``, ``arctan``, ``tukey``,
        ``tolerant``; helper-written: ``geman_mcclure``, ``welsch``, ``fair``, ``dcs``,
        ``tls``, ``l2_deadzone``).  Empty for L2 in g2o (no kernel) and when unsupported.
    args : tuple of float
        Constructor arguments in the library's own units.
    units : str
        What the arguments mean, for people.
    builtin : bool
        The library's own kernel (True) or written by rbench inside the library's
        extension point (the Ceres helper's LossFunctions).
    note : str
        Why this mapping (or why none exists).
    """

    library: str
    kernel: str
    supported: bool
    name: str = ""
    args: tuple[float, ...] = ()
    units: str = ""
    builtin: bool = True
    note: str = ""

    @property
    def call(self) -> str:
        """The constructor call as a user would type it (for ``rbench thresholds``)."""
        if not self.supported:
            return "unsupported"
        prefix = {"gtsam": "gtsam.noiseModel.mEstimator.", "g2o": "g2o.",
                  "ceres": "ceres::"}[self.library]
        if self.library == "g2o" and not self.name:
            return "no robust kernel"
        if self.library == "ceres":
            cls = _CERES_CLASS.get(self.name)
            if cls is None:
                return f"rbench helper loss {self.name}({_fmt(self.args)})"
            return f"{prefix}{cls}({_fmt(self.args)})" if self.args or cls != "TrivialLoss" \
                else f"{prefix}TrivialLoss()"
        return f"{prefix}{self.name}({_fmt(self.args)})"

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["args"] = list(self.args)
        d["call"] = self.call
        return d


_CERES_CLASS = {"trivial": "TrivialLoss", "huber": "HuberLoss", "soft_l1": "SoftLOneLoss",
                "cauchy": "CauchyLoss", "arctan": "ArctanLoss", "tukey": "TukeyLoss",
                "tolerant": "TolerantLoss"}


def _fmt(args) -> str:
    return ", ".join(f"{a:.10g}" for a in args)


def _sigma(k: Kernel) -> tuple[float, ...]:
    return (float(k.threshold),)


def _squared(k: Kernel) -> tuple[float, ...]:
    return (float(k.threshold) ** 2,)


# kernel -> (name, args(kernel), units, note); None = unsupported with the reason as note.
_GTSAM = {
    "l2": ("Null", lambda k: (), "", "no robust model; GTSAM's Null mEstimator has w = 1"),
    "huber": ("Huber", _sigma, "k, σ units", "Huber(k) on the whitened norm"),
    "cauchy": ("Cauchy", _sigma, "k, σ units", "the argument is explicit: the C++ default "
               "Cauchy is 0.1σ (P5)"),
    "geman-mcclure": ("GemanMcClure", _sigma, "k, σ units", "σ units in GTSAM (g2o's "
                      "takes k², P1)"),
    "tukey": ("Tukey", _sigma, "k, σ units", ""),
    "welsch": ("Welsch", _sigma, "k, σ units", "exp(−x²/k²), as canonical"),
    "fair": ("Fair", _sigma, "k, σ units", ""),
    "dcs": ("DCS", lambda k: (float(k.threshold),), "Φ, squared units",
            "GTSAM's DCS compares Φ with x² (P3)"),
    "tls": ("TruncatedLeastSquares", _sigma, "c̄, σ units",
            "inclusive at c̄ (P16); GNC uses barcSq = c̄²/2 instead (map_gnc)"),
    "l2-deadzone": ("L2WithDeadZone", _sigma, "k, σ units", ""),
    "pseudo-huber": None, "arctan": None, "tolerant": None, "barron": None,
}
_GTSAM_MISSING = ("GTSAM 4.3.0 has no such mEstimator (mEstimator.Custom would be rbench's "
                  "code, not the library's kernel)")

_G2O = {
    "l2": ("", lambda k: (), "", "no robust kernel on the edge: ρ(e) = e"),
    "huber": ("RobustKernelHuber", _sigma, "δ = k, σ units", ""),
    "cauchy": ("RobustKernelCauchy", _sigma, "δ = k, σ units", ""),
    "geman-mcclure": ("RobustKernelGemanMcClure", _squared, "δ = k², squared units",
                      "g2o's weight is δ²/(δ + e)², so δ plays k² (P1)"),
    "tukey": ("RobustKernelTukey", _sigma, "δ = k, σ units", ""),
    "welsch": ("RobustKernelWelsch", _sigma, "δ = k, σ units", ""),
    "fair": ("RobustKernelFair", _sigma, "δ = k, σ units", ""),
    "pseudo-huber": ("RobustKernelPseudoHuber", _sigma, "δ = k, σ units", ""),
    "tls": ("RobustKernelSaturated", _sigma, "δ = c̄, σ units", "inclusive at c̄ (P16)"),
    "dcs": None, "l2-deadzone": None, "arctan": None, "tolerant": None, "barron": None,
}
_G2O_MISSING = {
    "dcs": "g2o's RobustKernelDCS is not the canonical DCS: its weight "
           "4Φ²(Φ − e)/(Φ + e)³ is negative for e > Φ (P2; since g2o commit f0820744), and "
           "no δ reproduces min(1, (2Φ/(Φ + x²))²)",
}
_G2O_DEFAULT_MISSING = "g2o has no such robust kernel (P14)"

_CERES = {
    "l2": ("trivial", lambda k: (), "", "TrivialLoss: ρ(s) = s"),
    "huber": ("huber", _sigma, "a = k, σ units", ""),
    "pseudo-huber": ("soft_l1", _sigma, "a = k, σ units", "Ceres calls it SoftLOne"),
    "cauchy": ("cauchy", _sigma, "a = k, σ units", ""),
    "arctan": ("arctan", _squared, "a = k², squared units",
               "ArctanLoss(a) has weight 1/(1 + s²/a²) on s = x² (P11)"),
    "tukey": ("tukey", _sigma, "a = k, σ units", "C++ only (not bound in pyceres, P8)"),
    "tolerant": ("tolerant", lambda k: (float(k.threshold) ** 2, k.param("beta")),
                 "a = k², b = β, squared units",
                 "on s = x² (P11); Ceres adds the Triggs Hessian correction since ρ″ > 0 "
                 "(P12), so its steps differ from plain IRLS"),
    "geman-mcclure": ("geman_mcclure", _sigma, "k, σ units", ""),
    "welsch": ("welsch", _sigma, "k, σ units", ""),
    "fair": ("fair", _sigma, "k, σ units", ""),
    "dcs": ("dcs", lambda k: (float(k.threshold),), "Φ, squared units", ""),
    "tls": ("tls", _sigma, "c̄, σ units", "inclusive at c̄"),
    "l2-deadzone": ("l2_deadzone", _sigma, "k, σ units", ""),
    "barron": None,
}
_CERES_HELPER = {"geman_mcclure", "welsch", "fair", "dcs", "tls", "l2_deadzone"}
_CERES_MISSING = "neither Ceres nor rbench's Ceres helper implements Barron's loss"

_TABLES = {"gtsam": _GTSAM, "g2o": _G2O, "ceres": _CERES}


def map_kernel(kernel: Kernel, library: str) -> LibraryKernel:
    """``kernel`` (canonical, threshold resolved) as ``library``'s constructor."""
    table = _TABLES.get(library)
    if table is None:
        raise ConfigError(f"unknown library {library!r}; known: {', '.join(LIBRARIES)}")
    row = table[kernel.name]
    if row is None:
        note = {"gtsam": _GTSAM_MISSING, "ceres": _CERES_MISSING}.get(library) or \
            _G2O_MISSING.get(kernel.name, _G2O_DEFAULT_MISSING)
        return LibraryKernel(library, kernel.name, False, note=note)
    name, args, units, note = row
    builtin = not (library == "ceres" and name in _CERES_HELPER)
    if not builtin:
        note = (note + "; " if note else "") + \
            "Ceres has none: a LossFunction in rbench's helper (canonical ρ, ρ′, ρ″)"
    return LibraryKernel(library, kernel.name, True, name, tuple(args(kernel)), units,
                         builtin, note)


@dataclasses.dataclass(frozen=True)
class LibraryGnc:
    """GNC expressed for a library.  Only GTSAM has its own GNC (``GncLMOptimizer``);
    for g2o and Ceres rbench runs the outer loop (:mod:`rbench.gnc`) around the library
    and passes the canonical threshold c̄ (σ units)."""

    library: str
    loss: str                # "tls" or "gm"
    supported: bool
    call: str
    threshold: float         # c̄, σ units
    library_threshold: float  # what the library is given (GTSAM: barcSq = c̄²/2)
    note: str = ""


def map_gnc(kernel: Kernel, library: str) -> LibraryGnc:
    """GNC with canonical ``kernel`` (tls or geman-mcclure) for ``library``."""
    if kernel.name not in ("tls", "geman-mcclure"):
        raise ConfigError(f"GNC is defined for tls and geman-mcclure, not {kernel.name!r}")
    if library not in LIBRARIES:
        raise ConfigError(f"unknown library {library!r}; known: {', '.join(LIBRARIES)}")
    loss = "tls" if kernel.name == "tls" else "gm"
    c = float(kernel.threshold)
    if library == "gtsam":
        barc = 0.5 * c * c
        return LibraryGnc(library, loss, True,
                          f"GncLMParams(lossType={loss.upper()}); "
                          f"opt.setInlierCostThresholds({barc:.10g})", c, barc,
                          "barcSq is a cost ½x², c̄ = √(2·barcSq) (P15)" +
                          ("; GNC-GM's final kernel is canonical GM with k = c̄"
                           if loss == "gm" else ""))
    return LibraryGnc(library, loss, True, f"rbench GNC outer loop, c̄ = {c:.10g}", c, c,
                      f"{library} has no GNC: rbench re-weights the edges per outer "
                      f"iteration (rbench.gnc, Yang et al. 2020)")


def library_support(method, library: str) -> bool | str:
    """``True`` when ``library`` can run ``method`` (a :class:`rbench.methods.MethodSpec`),
    else the reason: what every library adapter's ``supports`` answers.  GNC runs
    everywhere (GTSAM's own, or rbench's outer loop); IRLS needs an exact kernel mapping,
    which does not depend on the edge dimension."""
    try:
        kernel = method.make_kernel(3)
    except ConfigError as exc:
        return str(exc)
    if method.strategy == "gnc":
        return True
    m = map_kernel(kernel, library)
    return True if m.supported else f"{library} cannot run {method.kernel}: {m.note}"


def mapping_table(kernel: Kernel) -> list[LibraryKernel]:
    """``kernel`` for every library, in :data:`LIBRARIES` order."""
    return [map_kernel(kernel, lib) for lib in LIBRARIES]


assert set(_GTSAM) == set(_G2O) == set(_CERES) == set(KERNELS), "mapping tables incomplete"

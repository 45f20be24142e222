r"""The threshold-mapping layer: one canonical kernel, each library's constructor.

rbench states every kernel once (:mod:`rbench.robust.kernels`: σ units, DCS's Φ squared, or a χ²
probability) and this module -- the only place that knows library units -- says what to pass
to GTSAM, g2o and Ceres so that the library's IRLS weight equals the canonical ``w(x)`` of
the whitened norm ``x``.  What each library feeds its kernel is below; P1-P16 label the
pitfalls this layer avoids, each stated where it is cited (here and in the rows' notes);
``tests/test_mapping_*.py`` re-checks each supported pair against the installed library,
not a copy of its formula.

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
  helper (``origin="rbench-written"``), evaluated from the canonical definitions.

Examples
--------
>>> from rbench.robust.kernels import make_kernel
>>> m = map_kernel(make_kernel("geman-mcclure", 1.5), "g2o")
>>> m.name, m.args
('RobustKernelGemanMcClure', (2.25,))
>>> map_kernel(make_kernel("dcs", 2.0), "g2o").supported
False
"""
from __future__ import annotations

import dataclasses
import json
import math

from rbench.errors import ConfigError
from rbench.robust.kernels import KERNELS, Kernel

LIBRARIES = ("gtsam", "g2o", "ceres")


ORIGINS = ("native", "rbench-written", "unsupported")
"""What a (kernel, library) row runs -- the one rule for "supported" (docs/
thresholds.md): ``native`` is the library's own class; ``rbench-written`` is code rbench ships
and runs inside the library (the Ceres helper's LossFunctions and GNC loop, rbench's GNC
outer loop around g2o); ``unsupported`` is neither, and the row's note says why.  A pair is
supported -- every adapter's declared ``Capabilities.kernel`` and so its ``supports()``
(:func:`rbench.solve.driver.refusal`) -- exactly when its origin is not ``unsupported``."""

#: the import line every library's ``call`` needs (Ceres' is JSON for rbench's helper)
IMPORTS = {"gtsam": "import gtsam", "g2o": "import g2opy as g2o", "ceres": ""}


def _py(args) -> str:
    """Arguments as Python / C++ source: ``repr`` is the shortest round-trip float."""
    return ", ".join(repr(float(a)) for a in args)


def _json(obj) -> str:
    """The JSON text rbench's Ceres helper reads (floats shortest round trip, no NaN)."""
    return json.dumps(obj, allow_nan=False)


class _Printed:
    """``to_dict`` of the printed mapping rows (:class:`LibraryKernel`, :class:`LibraryGnc`):
    the fields, the derived ``imports``, ``call`` and ``cpp``, and tuples as lists."""

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d.update(imports=self.imports, call=self.call, cpp=self.cpp)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}

    @property
    def imports(self) -> str:
        """The import line ``call`` needs ("" for Ceres' JSON and unsupported rows)."""
        return IMPORTS[self.library] if self.origin != "unsupported" else ""


@dataclasses.dataclass(frozen=True)
class LibraryKernel(_Printed):
    """One canonical kernel expressed for one library.

    Attributes
    ----------
    library : {"gtsam", "g2o", "ceres"}
    kernel : str
        Canonical kernel name.
    origin : {"native", "rbench-written", "unsupported"}
        :data:`ORIGINS`: the library's own class, a loss rbench writes inside the
        library's extension point (the Ceres helper's LossFunctions), or none
        (``note`` says why).
    name : str
        The library's identifier: a ``gtsam.noiseModel.mEstimator`` class, a g2o
        ``RobustKernel*`` class, or a Ceres loss name as rbench's Ceres helper spells it
        (``trivial``, ``huber``, ``soft_l1``, ``cauchy``, ``arctan``, ``tukey``,
        ``tolerant``; rbench-written: ``geman_mcclure``, ``welsch``, ``fair``, ``dcs``,
        ``tls``, ``l2_deadzone``).  Empty for L2 in g2o (no kernel) and when unsupported.
    args : tuple of float
        Constructor arguments in the library's own units.
    units : str
        What the arguments mean, for people.
    note : str
        Why this mapping (or why none exists).
    """

    library: str
    kernel: str
    origin: str
    name: str = ""
    args: tuple[float, ...] = ()
    units: str = ""
    note: str = ""

    @property
    def supported(self) -> bool:
        """The library can run this kernel exactly (``origin`` is not ``unsupported``)."""
        return self.origin != "unsupported"

    @property
    def call(self) -> str | None:
        """Exact code for the object (None when unsupported): a Python expression after
        :attr:`imports` for GTSAM (an mEstimator) and g2o (a ``g2opy`` robust kernel --
        ``import g2opy as g2o`` -- or ``None``: no kernel), and for Ceres the JSON spec
        rbench's helper reads (``rbench_ceres GRAPH SPEC OUT``)."""
        if not self.supported:
            return None
        if self.library == "gtsam":
            return f"gtsam.noiseModel.mEstimator.{self.name}({_py(self.args)})"
        if self.library == "g2o":
            return f"g2o.{self.name}({_py(self.args)})" if self.name else "None"
        return _json({"loss": {"name": self.name, "args": list(self.args)}})

    @property
    def cpp(self) -> str | None:
        """Ceres' own loss as C++ (``new ceres::HuberLoss(1.5)``); None otherwise."""
        if self.library != "ceres" or self.origin != "native":
            return None
        return f"new ceres::{_CERES_CLASS[self.name]}({_py(self.args)})"


_CERES_CLASS = {"trivial": "TrivialLoss", "huber": "HuberLoss", "soft_l1": "SoftLOneLoss",
                "cauchy": "CauchyLoss", "arctan": "ArctanLoss", "tukey": "TukeyLoss",
                "tolerant": "TolerantLoss"}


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
_GTSAM_MISSING = ("GTSAM 4.3.0 has no such mEstimator, and rbench writes none (an "
                  "mEstimator.Custom would call back into Python at every factor "
                  "evaluation; rbench's adapter does not build one)")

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
_G2O_DEFAULT_MISSING = ("g2o has no such robust kernel (P14), and rbench cannot write one: "
                        "g2opy's BaseRobustKernel has no constructor and g2o never calls a "
                        "Python subclass's robustify(), measured; cf. P6)")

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
        return LibraryKernel(library, kernel.name, "unsupported", note=note)
    name, args, units, note = row
    origin = "rbench-written" if library == "ceres" and name in _CERES_HELPER else "native"
    if origin == "rbench-written":
        note = (note + "; " if note else "") + \
            "Ceres has none: a LossFunction in rbench's helper (canonical ρ, ρ′, ρ″)"
    return LibraryKernel(library, kernel.name, origin, name, tuple(args(kernel)), units,
                         note)


_GNC_KERNEL = {"tls": "tls", "gm": "geman-mcclure"}


@dataclasses.dataclass(frozen=True)
class LibraryGnc(_Printed):
    """GNC expressed for a library.  Only GTSAM has its own GNC (``GncLMOptimizer``,
    ``origin="native"``); for g2o and Ceres rbench runs the outer loop (:mod:`rbench.robust.gnc`;
    ``origin="rbench-written"``) around the library and passes the canonical threshold c̄
    (σ units)."""

    library: str
    loss: str                # "tls" or "gm"
    origin: str              # "native" (GTSAM) or "rbench-written"
    threshold: float         # c̄, σ units
    library_threshold: float  # what the library is given (GTSAM: barcSq = c̄²/2)
    note: str = ""

    @property
    def imports(self) -> str:
        return IMPORTS["gtsam"] if self.library == "gtsam" else "import rbench.api"

    @property
    def call(self) -> str:
        """Exact code: GTSAM statements building ``optimizer`` from the user's ``graph``
        (``NonlinearFactorGraph``) and ``initial`` (``Values``); for g2o and Ceres the
        :class:`rbench.robust.methods.MethodSpec` rbench's adapter runs (its outer loop)."""
        if self.library == "gtsam":
            return (f"params = gtsam.GncLMParams()\n"
                    f"params.setLossType(gtsam.GncLossType.{self.loss.upper()})\n"
                    f"optimizer = gtsam.GncLMOptimizer(graph, initial, params)\n"
                    f"optimizer.setInlierCostThresholds({self.library_threshold!r})")
        return (f"rbench.api.MethodSpec(kernel={_GNC_KERNEL[self.loss]!r}, "
                f"threshold={self.threshold!r}, strategy='gnc')")

    cpp = None


@dataclasses.dataclass(frozen=True)
class GtsamLM:
    """The ``LevenbergMarquardtParams`` the GTSAM adapter runs (GTSAM 4.3.0's defaults,
    except the stopping tolerances: ``maxIterations`` and ``relativeErrorTol`` come from
    :class:`rbench.solve.interface.SolveOptions`, ``absoluteErrorTol`` is tiny so that the relative
    test decides, ``errorTol`` is 0).  The NumPy engine's GTSAM-exact LM
    (``adapters/numpy_irls/gtsam_lm.py``) reads the same numbers, so the two cannot drift;
    ``tests/test_gnc_exact.py`` checks them against a fresh ``LevenbergMarquardtParams``."""

    lambda_initial: float = 1e-5
    lambda_factor: float = 10.0
    lambda_upper_bound: float = 1e5
    lambda_lower_bound: float = 0.0
    min_model_fidelity: float = 1e-3
    absolute_error_tol: float = 1e-12
    error_tol: float = 0.0


GTSAM_LM = GtsamLM()


def map_gnc(kernel: Kernel, library: str) -> LibraryGnc:
    """GNC with canonical ``kernel`` (tls or geman-mcclure) for ``library``."""
    if kernel.name not in _GNC_KERNEL.values():
        raise ConfigError(f"GNC is defined for tls and geman-mcclure, not {kernel.name!r}")
    if library not in LIBRARIES:
        raise ConfigError(f"unknown library {library!r}; known: {', '.join(LIBRARIES)}")
    loss = next(g for g, name in _GNC_KERNEL.items() if name == kernel.name)
    c = float(kernel.threshold)
    if library == "gtsam":
        return LibraryGnc(library, loss, "native", c, 0.5 * c * c,
                          "barcSq is a cost ½x², c̄ = √(2·barcSq) (P15); graph and initial "
                          "are yours" + ("; GNC-GM's final kernel is canonical GM with "
                                         "k = c̄" if loss == "gm" else ""))
    return outer_loop_gnc(kernel, library)


def outer_loop_gnc(kernel: Kernel, library: str) -> LibraryGnc:
    """GNC run by rbench's outer loop (:mod:`rbench.robust.gnc`) around ``library``'s
    solve with fixed weights: the canonical threshold c̄ (σ units) as it is."""
    if kernel.name not in _GNC_KERNEL.values():
        raise ConfigError(f"GNC is defined for tls and geman-mcclure, not {kernel.name!r}")
    loss = next(g for g, name in _GNC_KERNEL.items() if name == kernel.name)
    c = float(kernel.threshold)
    return LibraryGnc(library, loss, "rbench-written", c, c,
                      f"{library} has no GNC: rbench re-weights the edges per outer "
                      f"iteration (rbench.robust.gnc, Yang et al. 2020); run it with rbench's "
                      f"{library} adapter (--adapter {library})")


@dataclasses.dataclass(frozen=True)
class LibraryAdaptive(_Printed):
    """Barron's kernel with α chosen per iteration (``adaptive-barron``) or annealed
    (``gnc-barron``) for a library: rbench's outer loop (:mod:`rbench.robust.adaptive`) around the
    library's solve with fixed weights (``origin="rbench-written"``), or ``unsupported``
    with the reason.  ``threshold`` is Barron's c, σ units."""

    library: str
    origin: str
    threshold: float
    note: str = ""

    @property
    def imports(self) -> str:
        return "import rbench.api" if self.origin != "unsupported" else ""

    @property
    def call(self) -> str | None:
        """The :class:`rbench.robust.methods.MethodSpec` rbench's adapter runs (None: unsupported)."""
        if self.origin == "unsupported":
            return None
        return (f"rbench.api.MethodSpec.parse('adaptive-barron', "
                f"threshold={self.threshold!r})  # or 'gnc-barron'")

    cpp = None


def map_adaptive(kernel: Kernel, library: str) -> LibraryAdaptive:
    """``adaptive-barron`` / ``gnc-barron`` at Barron's scale ``kernel.threshold`` for
    ``library``."""
    if library not in LIBRARIES:
        raise ConfigError(f"unknown library {library!r}; known: {', '.join(LIBRARIES)}")
    return outer_loop_adaptive(kernel, library)


def outer_loop_adaptive(kernel: Kernel, library: str) -> LibraryAdaptive:
    """``adaptive-barron`` / ``gnc-barron`` run by rbench's outer loop
    (:mod:`rbench.robust.adaptive`) around ``library``'s solve with fixed weights."""
    return LibraryAdaptive(library, "rbench-written", float(kernel.threshold),
                           f"{library} has no Barron loss: rbench re-weights the edges "
                           f"every outer iteration (rbench.robust.adaptive, Chebrolu et al. "
                           f"2021); run it with rbench's {library} adapter")


def mapping_table(kernel: Kernel) -> list[LibraryKernel]:
    """``kernel`` for every library, in :data:`LIBRARIES` order."""
    return [map_kernel(kernel, lib) for lib in LIBRARIES]


FILTERS = ("all",) + ORIGINS[:2]
"""``rbench thresholds --origin``: every row, or only one supported origin."""


def _strict(v):
    """A JSON-safe value: ±∞ (Barron's α) as the strings "inf" / "-inf"."""
    return ("inf" if v > 0 else "-inf") if isinstance(v, float) and math.isinf(v) else v


def report(kernel: Kernel, origin: str = "all") -> dict:
    """What ``rbench thresholds`` prints (its ``--json`` and, rendered, its text): the
    kernel, its rows for every library and, for tls / geman-mcclure, GNC's -- only those of
    ``origin`` (``"all"``, ``"native"`` or ``"rbench-written"``).  Strict JSON: no NaN or
    infinity (an infinite α is ``"inf"`` / ``"-inf"``; l2's threshold is None).  For barron
    ``adaptive`` holds the rows of ``adaptive-barron`` / ``gnc-barron`` (:func:`map_adaptive`)."""
    if origin not in FILTERS:
        raise ConfigError(f"origin must be one of {', '.join(FILTERS)}, got {origin!r}")
    gnc = [map_gnc(kernel, lib) for lib in LIBRARIES] \
        if kernel.name in _GNC_KERNEL.values() else []
    adaptive = [map_adaptive(kernel, lib) for lib in LIBRARIES] if kernel.name == "barron" \
        else []
    keep = lambda rows: [r.to_dict() for r in rows if origin in ("all", r.origin)]  # noqa: E731
    info = kernel.info
    return {"kernel": kernel.name,
            "threshold": kernel.threshold if info.has_threshold else None,
            "symbol": info.symbol, "units": info.units, "formula": info.formula,
            "params": {n: _strict(v) for n, v in kernel.params}, "origin": origin,
            "libraries": keep(mapping_table(kernel)), "gnc": keep(gnc),
            "adaptive": keep(adaptive)}


assert set(_GTSAM) == set(_G2O) == set(_CERES) == set(KERNELS), "mapping tables incomplete"

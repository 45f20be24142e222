"""A *method*: one canonical robust kernel with its threshold, plus a strategy.

The same :class:`MethodSpec` is given to every adapter; the mapping layer turns it into each
library's constructor.  Names as users type them: ``l2``, ``huber``, ``cauchy``, ...
(plain IRLS / Levenberg-Marquardt with that kernel), and ``gnc-tls``, ``gnc-gm``
(graduated non-convexity, Yang et al. RA-L 2020), ``sc`` / ``sc-sigmoid`` (switchable
constraints, Sünderhauf & Protzel IROS 2012) and ``max-mixture`` (Olson & Agarwal RSS 2012),
whose parameters :mod:`rbench.robust.switchable` defines, and ``adaptive-barron`` / ``gnc-barron``
(Barron's loss with α chosen from the residuals, Chebrolu et al. RA-L 2021, or annealed
from 2: :mod:`rbench.robust.adaptive`).  ``pcm+<method>`` runs PCM
(:mod:`rbench.robust.pcm`) on the loop closures first and ``<method>`` on those it keeps.
"""
from __future__ import annotations

import dataclasses
from typing import Any

from rbench.choices import GNC_MU0, GNC_SCHEDULES
from rbench.robust import adaptive
from rbench.errors import ConfigError, check_keys
from rbench.robust.pcm import DEFAULT_ODOM_PROB, DEFAULT_PAIR_PROB, PcmParams

#: Barron's loss with α from the residuals, or annealed (rbench.robust.adaptive)
ADAPTIVE_STRATEGIES = adaptive.STRATEGIES
STRATEGIES = ("irls", "gnc", "sc", "sc-sigmoid", "max-mixture", *ADAPTIVE_STRATEGIES)
#: strategies with their own model instead of a kernel (rbench.robust.switchable)
MODEL_STRATEGIES = STRATEGIES[2:5]
ROBUSTIFY = ("loops", "all")
#: GNC's reference algorithm: the authors' implementation in GTSAM (``GncOptimizer``), which
#: the default schedule reproduces on every adapter; the others are variants with names of
#: their own (``gnc-tls-restart``, ``gnc-tls-fast-gate``, ...: :attr:`MethodSpec.label`)
GNC_REFERENCE_SCHEDULE = "gtsam"
GNC_KERNELS = ("tls", "geman-mcclure")
PREFILTERS = ("pcm",)


def _gnc_variant(name: str):
    """``("gnc-tls", {"gnc_schedule": "fast", "gnc_mu0": "gate"})`` for a GNC variant's
    name (``gnc-<tls|gm>[-<schedule>][-<mu0>]``, schedule not the reference one); None for
    any other name."""
    for base in ("gnc-tls", "gnc-gm"):
        if not name.startswith(base + "-"):
            continue
        rest, fields = name[len(base) + 1:].split("-"), {}
        if rest and rest[0] in GNC_SCHEDULES and rest[0] != GNC_REFERENCE_SCHEDULE:
            fields["gnc_schedule"] = rest.pop(0)
        if rest and rest[0] in GNC_MU0 and rest[0] != "all":
            fields["gnc_mu0"] = rest.pop(0)
        return (base, fields) if fields and not rest else None
    return None


#: the GNC variants with a name of their own (:attr:`MethodSpec.label`), as ``rbench
#: methods`` lists them: every non-reference schedule, and each with the gated first
#: control parameter (not with the reference schedule, whose GncOptimizer computes its own)
GNC_VARIANTS = tuple(f"gnc-{k}-{s}{g}" for k in ("tls", "gm")
                     for s in GNC_SCHEDULES if s != GNC_REFERENCE_SCHEDULE
                     for g in ("", "-gate"))


def plugin_strategies() -> dict[str, str]:
    """Strategies plugins add (:func:`rbench.plugins.strategies`): ``{name: the canonical
    kernel it weighs edges with}``; each is also a method name (``--method NAME``)."""
    from rbench import plugins

    return {name: dict(p.obj.strategies)[name] for name, p in plugins.strategies().items()}
#: MethodSpec fields of the PCM pre-filter, and their defaults
PCM_FIELDS = {"pcm_odom_prob": DEFAULT_ODOM_PROB, "pcm_prob": DEFAULT_PAIR_PROB,
              "pcm_clique": "auto"}


@dataclasses.dataclass(frozen=True)
class MethodSpec:
    """What to run.

    Attributes
    ----------
    kernel : str
        Canonical kernel name (see ``rbench.robust.kernels.KERNELS``).
    threshold : float or None
        The kernel's parameter in its canonical units (sigma units; squared units for DCS's
        Phi).  None: the kernel's default, or ``probability``.
    probability : float or None
        Alternatively a chi-square probability for the edge's dimension d: the threshold is
        ``sqrt(chi2.ppf(p, d))`` (sigma units) or ``chi2.ppf(p, d)`` (squared units).
    strategy : {"irls", "gnc", "sc", "sc-sigmoid", "max-mixture"}
        Plain iteratively reweighted least squares inside GN/LM, GNC around it, or a model
        of its own (switchable constraints, max-mixture: :mod:`rbench.robust.switchable`; their
        ``kernel`` is ``l2``, their threshold in σ units, ``params`` ``xi`` / ``w``), or
        ``adaptive-barron`` / ``gnc-barron`` (:mod:`rbench.robust.adaptive`: ``kernel`` ``barron``,
        threshold Barron's c in σ units, ``params`` ``alpha_min``, ``tau`` / ``alpha``,
        ``steps``; ``gnc_max_outer`` and ``gnc_inner_iterations`` cap their outer loop).
    robustify : {"loops", "all"}
        Edges the kernel applies to: loop closures only (odometry trusted, the default) or
        every edge.  For GNC the non-robustified edges are the known inliers.
    params : tuple of (name, value)
        Extra kernel parameters (Barron's alpha, Tolerant's beta).
    gnc_step : float
        GNC control-parameter factor per outer iteration (paper and GTSAM: 1.4).
    gnc_schedule : {"gtsam", "restart", "warm", "fast"}
        "gtsam" (default, the reference algorithm: Yang et al.'s own implementation in
        GTSAM): ``GncLMOptimizer``'s loop line for line (:func:`rbench.robust.gnc.run_gtsam`),
        every inner solve run to convergence from the initial values -- on GTSAM by
        ``GncLMOptimizer`` itself, in the NumPy engine by GTSAM's own LM
        (``adapters/numpy_irls/gtsam_lm.py``, so it reproduces GTSAM's result), on g2o and
        Ceres by their own LM.  The others are variants, each a method name of its own
        (``gnc-tls-restart`` ...): "restart": ``gnc_inner_iterations`` LM iterations from
        the initial values per outer iteration, then one full solve.  "warm": the inner iterations continue from the previous estimate.  "fast":
        safeguarded warm starts, inner steps until the cost decrease falls below
        ``gnc_inner_tol``, stop on binary weights only (:func:`rbench.robust.gnc.run_fast`).
        The measurements behind the default: docs/methods.md "GNC", BENCHMARKS.md.
    gnc_max_outer : int
        Cap on GNC outer iterations.
    gnc_inner_iterations : int
        LM iterations per outer iteration ("restart" and "warm").
    gnc_inner_tol : float
        "fast" only: an outer iteration's inner steps stop once one lowers the weighted
        cost by less than this fraction; in (0, 1).
    gnc_mu0 : {"all", "gate"}
        Where GNC's first control parameter comes from (:func:`rbench.robust.gnc.start_mu`).
        "all" (default): the paper's rule over every robustified edge at the initial
        guess, so the first surrogate is convex for all of them and the first solves are
        close to least squares, whatever the guess.  "gate": the same rule over only the
        edges inside the threshold at the initial guess, so edges far outside it start
        near weight 0: it trusts the guess, and is meant for a robust initialization
        (``--init robust-chordal``); from a poor guess it drops true loop closures.  Not
        with the "gtsam" schedule (``GncOptimizer`` computes its own).
    """

    kernel: str = "l2"
    threshold: float | None = None
    probability: float | None = None
    strategy: str = "irls"
    robustify: str = "loops"
    params: tuple[tuple[str, float], ...] = ()
    gnc_step: float = 1.4
    gnc_schedule: str = GNC_REFERENCE_SCHEDULE
    gnc_max_outer: int = 100
    gnc_inner_iterations: int = 3
    gnc_inner_tol: float = 1e-3
    gnc_mu0: str = "all"
    prefilter: str | None = None
    pcm_odom_prob: float = DEFAULT_ODOM_PROB
    pcm_prob: float = DEFAULT_PAIR_PROB
    pcm_clique: str = "auto"

    def __post_init__(self):
        from rbench.robust.kernels import resolve_name

        object.__setattr__(self, "kernel", resolve_name(self.kernel))   # ConfigError if unknown
        if self.strategy not in STRATEGIES and self.strategy not in plugin_strategies():
            raise ConfigError(f"strategy must be one of "
                              f"{', '.join([*STRATEGIES, *plugin_strategies()])}")
        if self.robustify not in ROBUSTIFY:
            raise ConfigError(f"robustify must be one of {', '.join(ROBUSTIFY)}")
        if self.threshold is not None and self.probability is not None:
            raise ConfigError("give a threshold or a probability, not both")
        if self.probability is not None and not 0.0 < self.probability < 1.0:
            raise ConfigError(f"probability must be in (0, 1), got {self.probability}")
        if self.threshold is not None and not self.threshold > 0:
            raise ConfigError(f"threshold must be positive, got {self.threshold}")
        object.__setattr__(self, "params", tuple(sorted((str(k), float(v))
                                                        for k, v in dict(self.params).items())))
        if self.strategy in MODEL_STRATEGIES:
            from rbench.robust import switchable

            if self.kernel != "l2":
                raise ConfigError(f"{self.strategy} uses no kernel (kernel must be 'l2')")
            switchable.check(self)
        if self.strategy in ADAPTIVE_STRATEGIES:
            if self.kernel != "barron":
                raise ConfigError(f"{self.strategy} is Barron's loss (kernel must be 'barron')")
            if self.probability is not None:
                raise ConfigError(f"{self.strategy}: give Barron's scale c as a threshold "
                                  "(sigma units), not a probability")
            adaptive.check(self)
        if self.strategy == "gnc":
            if self.kernel not in GNC_KERNELS:
                raise ConfigError(f"GNC is defined for {', '.join(GNC_KERNELS)}, not "
                                  f"{self.kernel!r}")
            if self.gnc_schedule not in GNC_SCHEDULES:
                raise ConfigError(f"gnc_schedule must be one of {', '.join(GNC_SCHEDULES)}")
            if not self.gnc_step > 1.0:
                raise ConfigError("gnc_step must be > 1")
            if self.gnc_max_outer < 1 or self.gnc_inner_iterations < 1:
                raise ConfigError("gnc_max_outer and gnc_inner_iterations must be >= 1")
            if not 0.0 < self.gnc_inner_tol < 1.0:
                raise ConfigError(f"gnc_inner_tol must be in (0, 1), got {self.gnc_inner_tol}")
            if self.gnc_mu0 not in GNC_MU0:
                raise ConfigError(f"gnc_mu0 must be one of {', '.join(GNC_MU0)}, "
                                  f"got {self.gnc_mu0!r}")
            if self.gnc_mu0 != "all" and self.gnc_schedule == "gtsam":
                raise ConfigError("gnc_mu0 = 'gate' does not apply to the 'gtsam' schedule "
                                  "(GncOptimizer, the reference, computes its own first "
                                  "parameter); the gated variants are "
                                  f"{', '.join(v for v in GNC_VARIANTS if v.endswith('-gate'))}")
        if self.prefilter is not None and self.prefilter not in PREFILTERS:
            raise ConfigError(f"prefilter must be one of {', '.join(PREFILTERS)}, "
                              f"got {self.prefilter!r}")
        if self.prefilter is None:
            given = [f for f, v in PCM_FIELDS.items() if getattr(self, f) != v]
            if given:
                raise ConfigError(f"{', '.join(given)} apply to pcm+ methods only "
                                  f"(e.g. pcm+{self.label})")
        self.pcm_params()                                     # ConfigError if bad

    def pcm_params(self) -> PcmParams:
        return PcmParams(self.pcm_odom_prob, self.pcm_prob, self.pcm_clique)

    @property
    def inner(self) -> "MethodSpec":
        """The method without its pre-filter: what the adapter solves."""
        return dataclasses.replace(self, prefilter=None, **PCM_FIELDS)

    @classmethod
    def parse(cls, name: str, **kw) -> "MethodSpec":
        """``"gnc-tls"`` / ``"gnc-gm"`` -> GNC; ``"sc"``, ``"sc-sigmoid"``,
        ``"max-mixture"`` -> that model; any other name -> IRLS with that kernel;
        ``"pcm+<name>"`` -> the same with the PCM pre-filter."""
        from rbench.robust.kernels import KERNELS, resolve_name

        if "+" in name:
            pre, _, rest = name.partition("+")
            if pre not in PREFILTERS or "prefilter" in kw:
                raise ConfigError(f"unknown pre-filter {pre!r} in method {name!r}; known: "
                                  f"{', '.join(p + '+<method>' for p in PREFILTERS)}")
            return cls.parse(rest, prefilter=pre, **kw)
        if name in MODEL_STRATEGIES:
            return cls(kernel="l2", strategy=name, **kw)
        if name in ADAPTIVE_STRATEGIES:
            return cls(kernel="barron", strategy=name, **kw)
        if name not in KERNELS and name in plugin_strategies():
            return cls(kernel=plugin_strategies()[name], strategy=name, **kw)
        variant = _gnc_variant(name)
        if variant is not None:
            base, fields = variant
            clash = {f for f in fields if f in kw and kw[f] != fields[f]}
            if clash:
                raise ConfigError(f"method {name!r} is {base} with "
                                  f"{', '.join(f'{f}={fields[f]!r}' for f in sorted(clash))}; "
                                  f"it cannot take {', '.join(f'{f}={kw[f]!r}' for f in sorted(clash))}"
                                  f" (use {base} with those options)")
            return cls.parse(base, **{**kw, **fields})
        aliases = {"gnc-gm": "geman-mcclure", "gm": "geman-mcclure", "gnc-tls": "tls"}
        gnc = name.startswith("gnc-")
        kernel = aliases.get(name, name[4:] if gnc else name)
        try:
            resolve_name(kernel)
        except ConfigError:
            import difflib

            known = list(KERNELS) + ["gnc-tls", "gnc-gm", *GNC_VARIANTS, *MODEL_STRATEGIES,
                                     *ADAPTIVE_STRATEGIES, *plugin_strategies()]
            close = difflib.get_close_matches(name, known, n=3, cutoff=0.6)
            hint = f" Did you mean {', '.join(close)}?" if close else ""
            raise ConfigError(f"unknown method {name!r}.{hint} Known methods: "
                              f"{', '.join(known)}, each also as pcm+<method>.") from None
        return cls(kernel=kernel, strategy="gnc" if gnc else "irls", **kw)

    @property
    def label(self) -> str:
        if self.strategy in MODEL_STRATEGIES or self.strategy not in ("irls", "gnc"):
            label = self.strategy                  # adaptive, a plugin's strategy
            return label if self.prefilter is None else f"{self.prefilter}+{label}"
        k = "gm" if self.kernel == "geman-mcclure" else self.kernel
        label = f"gnc-{k}" if self.strategy == "gnc" else self.kernel
        if self.strategy == "gnc":                 # a variant has a name of its own
            if self.gnc_schedule != GNC_REFERENCE_SCHEDULE:
                label += f"-{self.gnc_schedule}"
            if self.gnc_mu0 != "all":
                label += f"-{self.gnc_mu0}"
        return label if self.prefilter is None else f"{self.prefilter}+{label}"

    def robust_mask(self, graph):
        """Edges of ``graph`` the kernel (or GNC) applies to: loop closures, or every edge
        with ``robustify="all"``.  The others are trusted (GNC's known inliers)."""
        import numpy as np

        return graph.loop_mask.copy() if self.robustify == "loops" \
            else np.ones(graph.n_edges, bool)

    def make_kernel(self, dof: int):
        """The canonical :class:`rbench.robust.kernels.Kernel` for edges of dimension ``dof``
        (``l2`` for SC and max-mixture, which have models instead; for the adaptive
        strategies Barron's at α = 2, where both start, with the method's c)."""
        from rbench.robust.kernels import make_kernel

        if self.strategy in MODEL_STRATEGIES:
            return make_kernel("l2")
        if self.strategy in ADAPTIVE_STRATEGIES:
            return make_kernel("barron", adaptive.DEFAULT_C if self.threshold is None else
                               self.threshold, alpha=2.0)
        return make_kernel(self.kernel, self.threshold, probability=self.probability, dof=dof,
                           **dict(self.params))

    def to_dict(self) -> dict[str, Any]:
        """Plain dict; without a pre-filter its fields are left out, so specs (and run
        keys) of methods without one are what they were before pre-filters existed."""
        d = dataclasses.asdict(self)
        d["params"] = dict(self.params)
        if self.prefilter is None:
            for f in ("prefilter", *PCM_FIELDS):
                del d[f]
        if self.gnc_schedule != "fast":     # run keys of the other schedules unchanged
            del d["gnc_inner_tol"]
        if self.gnc_mu0 == "all":
            del d["gnc_mu0"]
        if self.strategy != "gnc":          # fields the method does not use
            for f in ("gnc_step", "gnc_schedule"):
                d.pop(f)
            if self.strategy not in ADAPTIVE_STRATEGIES:
                d.pop("gnc_max_outer"), d.pop("gnc_inner_iterations")
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "MethodSpec":
        """Inverse of :meth:`to_dict`; unknown keys are an error."""
        d = check_keys(cls, d, "method")
        if isinstance(d.get("params"), dict):
            d["params"] = tuple(d["params"].items())
        return cls(**d)


#: kernels without a default threshold or with required parameters, as listed in the
#: methods matrix (``rbench methods``): a placeholder value (availability does not depend
#: on it)
MATRIX_PLACEHOLDERS: dict[str, dict[str, Any]] = {
    "tolerant": {"params": (("beta", 1.0),), "threshold": 1.0},
    "barron": {"params": (("alpha", 1.0),)},
}


#: the reference algorithm of each strategy with its own name: ``(algorithm, source)``;
#: every adapter that runs the name runs this (``rbench methods``, :func:`reference`)
STRATEGY_REFERENCES = {
    "gnc": ("graduated non-convexity as GTSAM's GncOptimizer: an L2 solve, then mu from the "
            "largest residual, weights from the kernel at mu, every inner solve run to "
            "convergence from the initial values, mu updated by gnc_step until the weights "
            "are binary (TLS) or mu = 1 (GM)",
            "Yang, Antonante, Tzoumas, Carlone, Graduated Non-Convexity for Robust Spatial "
            "Perception, RA-L 2020; the authors' gtsam/nonlinear/GncOptimizer.h"),
    "sc": ("switchable constraints, linear switch s in [0, 1] per robust edge with a "
           "Gaussian prior (gamma = 1, Xi = 1/k^2), optimised jointly with the poses",
           "Suenderhauf & Protzel, Switchable Constraints for Robust Pose Graph SLAM, IROS "
           "2012; Vertigo's VertexSwitchLinear / SwitchVariableLinear"),
    "sc-sigmoid": ("switchable constraints, sigmoid switch Psi(s) = 1/(1 + e^-s), s in "
                   "[-10, 10], prior gamma = 10, Xi = 20^2",
                   "Suenderhauf & Protzel, IROS 2012; Vertigo's SwitchVariableSigmoid"),
    "max-mixture": ("max-mixture of the inlier Gaussian and a null hypothesis (information "
                    "scaled by w), the more likely component at each linearization",
                    "Olson & Agarwal, Inference on Networks of Mixtures for Robust Robot "
                    "Mapping, RSS 2012 / IJRR 2013; Vertigo's EdgeSE2MaxMixture"),
    "adaptive-barron": ("IRLS with Barron's kernel, its shape alpha re-chosen from the "
                        "residuals (truncated-density likelihood) every outer iteration",
                        "Chebrolu, Laebe, Vysotska, Behley, Stachniss, Adaptive Robust "
                        "Kernels for Non-Linear Least Squares Problems, RA-L 2021"),
    "gnc-barron": ("graduated non-convexity over Barron's alpha: alpha annealed from 2 "
                   "towards alpha_min, an inner solve at each step",
                   "Barron, A General and Adaptive Robust Loss Function, CVPR 2019, sec. 3"),
}
#: what each GNC schedule other than the reference one does (a variant's description)
GNC_SCHEDULE_NOTES = {
    "restart": "gnc_inner_iterations LM iterations from the initial values per outer "
               "iteration, then one full solve",
    "warm": "the inner iterations continue from the previous estimate",
    "fast": "safeguarded warm starts, inner steps until the cost decrease falls below "
            "gnc_inner_tol, stop on binary weights",
}


def reference(method: "MethodSpec") -> tuple[str, str]:
    """``(algorithm, source)``: the one algorithm ``method``'s name stands for on every
    adapter (``rbench methods``).  A GNC variant is rbench's variant of the reference GNC;
    a ``pcm+`` method is PCM's pre-filter, then its inner method's reference."""
    from rbench.robust.kernels import KERNELS

    if method.prefilter is not None:
        algo, src = reference(method.inner)
        return (f"PCM pre-filter (pairwise consistency, maximum clique; in rbench, the same "
                f"on every adapter), then {method.inner.label}: {algo}",
                f"Mangelson, Dominic, Eustice, Vasudevan, Pairwise Consistent Measurement Set "
                f"Maximization for Robust Multi-robot Map Merging, ICRA 2018; {src}")
    if method.strategy == "irls":
        info = KERNELS[method.kernel]
        return (f"IRLS with the canonical kernel, {info.formula} (threshold mapped exactly "
                f"to each library's kernel)", info.paper)
    if method.strategy == "gnc":
        algo, src = STRATEGY_REFERENCES["gnc"]
        parts = []
        if method.gnc_schedule != GNC_REFERENCE_SCHEDULE:
            parts.append(f"{method.gnc_schedule} schedule ("
                         f"{GNC_SCHEDULE_NOTES[method.gnc_schedule]})")
        if method.gnc_mu0 != "all":
            parts.append("first mu from the robust edges inside the threshold at the start")
        if parts:
            base = "gnc-tls" if method.kernel == "tls" else "gnc-gm"
            return (f"rbench's variant of {base}: {'; '.join(parts)}", "rbench (docs/methods.md 'GNC')")
        return algo, src
    if method.strategy in STRATEGY_REFERENCES:
        return STRATEGY_REFERENCES[method.strategy]
    return (f"the plugin strategy {method.strategy!r}", "its plugin's documentation")


def method_matrix(prefilters: bool = False) -> dict[str, MethodSpec]:
    """Every method name of the methods matrix (each canonical kernel with IRLS, then
    ``gnc-tls``, ``gnc-gm``, ``sc``, ``sc-sigmoid``, ``max-mixture``, ``adaptive-barron``
    and ``gnc-barron``, then the strategies plugins add; with
    ``prefilters`` each of them as ``pcm+<method>`` too, as ``rbench methods`` lists them)
    with the spec it stands for.  Adapters are asked about the methods without pre-filter
    only: the pre-filter runs in rbench."""
    from rbench.robust.kernels import KERNELS

    names = list(KERNELS) + ["gnc-tls", "gnc-gm", *GNC_VARIANTS, *MODEL_STRATEGIES,
                             *ADAPTIVE_STRATEGIES, *plugin_strategies()]
    pre = ("", *(f + "+" for f in PREFILTERS)) if prefilters else ("",)
    return {p + n: MethodSpec.parse(p + n, **MATRIX_PLACEHOLDERS.get(n, {}))
            for p in pre for n in names}

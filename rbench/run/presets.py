"""Presets: a method together with the initial guess it is meant to start from, under one
name (``--method robust-start``, ``methods = [{name = "robust-start"}]``,
``rbench.api.preset_spec``).

A preset is not a new algorithm: it expands to a method name and an ``init``, and a run of it
is exactly the run of its expansion -- the record keeps the expansion (``spec.method``,
``spec.options.initial``) and adds the preset's name (``spec.preset``), which is the label
tables, plots and baselines show.  Asking for a preset together with a conflicting
initial guess or GNC option is a user error, never a silent override.

A guarded preset (``fallback`` set) trusts neither its start nor its answer blindly.

*The start guard* compares its ``init`` with the file's own initial guess under the
method's objective (:func:`rbench.run.spec.objective`: TLS at the method's threshold for
GNC-TLS) and starts from the lower one; when the file's guess wins it runs ``fallback``
instead, at its own defaults (:func:`rbench.run.spec.guarded`).  Why: identity outliers
near the trajectory (perceptual aliasing, the riSAM models) pull the robust chordal
rotations, so that start can be worse than the file's, and the gated GNC then trusts it
(issue 27).  For ``robust-start`` the fallback is ``dcs`` (Φ = 1): from the file's guess
GNC-TLS stops at worse minima under aliasing where DCS reaches X*.

*The answer guard* (:func:`rbench.run.spec.judged`, :func:`fallback_wins`): when the start
guard kept the robust start, ``fallback`` also runs from the file's guess and the two
answers are compared by what neither method may change -- the edges it does not robustify
(odometry, priors): the preset's answer gives way when it strains those known inliers
clearly more while the fallback keeps nearly as many loop closures.  Why not an objective:
TLS scores the recipe's 0.2-1.5 m-off answers on INTEL at 50 % random / grouped outliers
below X* (they accept a few outliers), and DCS scores its own answer 1.35 m off X* below X*
on M3500 at 50 % random (seed 0), where the recipe reaches X*; an answer bent by accepted
outliers must bend the odometry, and one that keeps fewer loop closures is not preferred
for fitting it (BENCHMARKS.md "Guarded robust start").  It costs one ``fallback`` solve
(counted in the run's solver time).

The record states the branches: ``extra.guard_start`` (the start guard's choice) with
``extra.guard_objective_init`` / ``extra.guard_objective_file``; ``extra.answer``
("preset" or "fallback") with ``extra.answer_strain_*`` / ``extra.answer_kept_*``;
``extra.start`` (the start of the answer kept), ``extra.fallback`` (the method whose answer
it is, when it is the fallback's) and the adapter's own account (``extra.gnc_mu0``, ...).
"""
from __future__ import annotations

import dataclasses

from rbench.errors import ConfigError


#: the answer guard (:func:`fallback_wins`): the chi-square probability of the gate a loop
#: closure must pass to count as kept, the factor by which the preset's answer must strain
#: the known inliers more than the fallback's, and the share of the preset's kept loop
#: closures the fallback must keep too
JUDGE_GATE_PROB = 0.99
JUDGE_STRAIN_FACTOR = 1.05
JUDGE_KEEP_SHARE = 0.98


def fallback_wins(preset: tuple[float, int], fallback: tuple[float, int]) -> bool:
    """The answer guard: ``(strain, kept)`` of the preset's and the fallback's answers
    (:func:`rbench.run.spec.known_inlier_strain`).  The fallback's answer is taken when the
    preset's strains the known inliers (odometry, priors) more than
    :data:`JUDGE_STRAIN_FACTOR` times as much while the fallback keeps at least
    :data:`JUDGE_KEEP_SHARE` of the loop closures the preset keeps.  Why: an answer bent by
    accepted outliers (or by rejected true loop closures) must bend the odometry, which is
    never robustified; the second condition stops a fallback that simply dropped true loop
    closures (and so relaxed the odometry) from winning.  Both are ratios, so the rule does
    not depend on how the dataset scales its information matrices."""
    (s_p, k_p), (s_f, k_f) = preset, fallback
    return s_p > JUDGE_STRAIN_FACTOR * s_f and k_f >= JUDGE_KEEP_SHARE * k_p


@dataclasses.dataclass(frozen=True)
class Preset:
    """``name`` = ``method`` (a method name, :meth:`rbench.robust.methods.MethodSpec.parse`)
    started from ``init`` (an :class:`rbench.init.strategies.InitSpec` text); ``about``
    says what it is for and where it was measured."""

    name: str
    method: str
    init: str
    about: str
    #: the method run when the file's own initial guess beats ``init`` (None: unguarded)
    fallback: str | None = None


PRESETS: dict[str, Preset] = {p.name: p for p in (
    Preset("robust-start", "gnc-tls-fast-gate", "robust-chordal",
           "GNC-TLS (fast schedule, gated first control parameter) from the robust chordal "
           "initial guess, guarded: where the file's own initial guess has the lower TLS "
           "objective (perceptual aliasing pulls the chordal rotations), dcs from the "
           "file's guess instead; and where its answer strains the odometry clearly more "
           "than dcs's from the file's guess while dcs keeps as many loop closures, dcs's "
           "answer -- BENCHMARKS.md, \"Guarded robust start\"",
           fallback="dcs"),
)}


def expand(name: str, init: str | None = None) -> Preset | None:
    """The preset called ``name`` (None if ``name`` is no preset), checked against an
    explicitly given ``init``: a different one is a :class:`ConfigError`."""
    p = PRESETS.get(name)
    if p is None:
        return None
    if init is not None and init != p.init:
        from rbench.init.strategies import InitSpec

        if InitSpec.parse(init).label != InitSpec.parse(p.init).label:
            raise ConfigError(f"method {name!r} is {p.method} from init {p.init!r}; it cannot "
                              f"take init {init!r} (use --method {p.method} --init {init})")
    return p


def refusal(name: str | None, adapter) -> str | None:
    """Why ``adapter`` cannot run the preset ``name``'s ``fallback`` (None: it can, or
    ``name`` is no guarded preset): the preset is then unsupported there, since its guard
    may pick either branch."""
    from rbench.robust.methods import MethodSpec

    p = PRESETS.get(name) if name else None
    if p is None or p.fallback is None:
        return None
    ok = adapter.supports(MethodSpec.parse(p.fallback))
    return None if ok is True else f"its fallback {p.fallback} (the guard's other branch): {ok}"


"""Presets: a method together with the initial guess it is meant to start from, under one
name (``--method robust-start``, ``methods = [{name = "robust-start"}]``,
``rbench.api.preset_spec``).

A preset is not a new algorithm: it expands to a method name and an ``init``, and a run of it
is exactly the run of its expansion -- the record keeps the expansion (``spec.method``,
``spec.options.initial``) and adds the preset's name (``spec.preset``), which is the label
tables, plots and baselines show.  Asking for a preset together with a conflicting
initial guess or GNC option is a user error, never a silent override.

A guarded preset (``fallback`` set) trusts neither its start nor its answer blindly
(:mod:`rbench.run.guard` runs both guards).

*The start guard* compares its ``init`` with the file's own initial guess under the
method's objective (:func:`rbench.run.objective.objective`: TLS at the method's threshold
for GNC-TLS) and starts from the lower one; when the file's guess wins it runs
``fallback`` instead, at its own defaults.  Why: identity outliers near the trajectory
(perceptual aliasing, the riSAM models) pull the robust chordal rotations, so that start
can be worse than the file's, and the gated GNC then trusts it (issue 27).  For
``robust-start`` the fallback is ``dcs`` (Φ = 1): from the file's guess GNC-TLS stops at
worse minima under aliasing where DCS reaches X*.

*The answer guard* (:func:`choose`): the preset's answer is weighed against the
fallback's from the file's guess, and -- when the robust start is in doubt (the start
guard rejected it, or the fallback's answer was preferred) -- against a
``second_opinion`` from the file's guess too (``gnc-tls``, GTSAM's schedule).  The
robust start is in doubt, too, where its answer pushes known inliers (odometry, priors)
outside the chi2(0.99) gate a loop closure must pass to count as kept while the
fallback's answer keeps every one inside (:func:`doubts`): an answer bent by a group of
mutually consistent outliers can keep far more loop closures than a ``dcs`` answer that
dropped true ones, and win on the objective against it, while only a third answer shows
that it lost on the objective to X* (CSAIL with grouped close identity outliers at
10 %).  Two answers that keep nearly as many loop closures are told apart by the edges no
method robustifies (odometry, priors: inliers by assumption): the one that strains them
clearly more is *bent* -- an answer bent by accepted outliers must bend the odometry.
Two that keep clearly different numbers are told apart by the preset method's own objective,
which counts the loop closures one of them dropped.  The earliest answer that gives way
to no other is kept (the preset's first).  Why not the objective alone: TLS scores
answers that accepted an outlier or two below X* (the recipe's 0.2-1.5 m-off answers on
INTEL at 50 % random / grouped outliers; DCS's 1.35 m-off answer on M3500 at 50 %
random, seed 0); why not the strain alone: an answer that dropped true loop closures
relaxes the odometry too (DCS keeping 51 of CSAIL's 128 under grouped close identity
outliers, where GNC-TLS keeps all 128: BENCHMARKS.md "Guarded robust start").  The guard
costs one ``fallback`` solve, and a ``second_opinion`` solve where it is in doubt
(counted in the run's solver time, each within what is left of the run's timeout).

The record states the branches: ``extra.guard_start`` (the start guard's choice) with
``extra.guard_objective_init`` / ``extra.guard_objective_file``; ``extra.answer``
("preset", "fallback" or "second") with ``extra.answer_strain_<branch>`` /
``answer_kept_<branch>`` / ``answer_outside_<branch>`` (known inliers outside the gate) /
``answer_objective_<branch>`` for each answer weighed;
``extra.start`` (the start of the answer kept), ``extra.fallback`` (the method whose
answer it is, when it is not the preset's) and the adapter's own account
(``extra.gnc_mu0``, ...).
"""
from __future__ import annotations

import dataclasses

from rbench.errors import ConfigError


#: the answer guard (:func:`bent`): the factor by which an answer must strain the known
#: inliers more than another's, and the share of its kept loop closures the other must
#: keep too, for it to be set aside as bent; the same share tells two answers that keep
#: nearly as many loop closures (:func:`near`) from two that do not.  1 % is enough
#: because the test is two-sided: an answer that accepted a single outlier bends the
#: odometry 2 % (INTEL 80 % random, seed 2), while one optimum reached by two solvers
#: differs by far less (BENCHMARKS.md "Guarded robust start", the strain factor)
JUDGE_STRAIN_FACTOR = 1.01
JUDGE_KEEP_SHARE = 0.98


@dataclasses.dataclass(frozen=True)
class Answer:
    """An answer as the answer guard weighs it: ``strain`` (the known inliers' sum of x^2),
    ``kept`` (loop closures inside the gate) and ``outside`` (known inliers outside it),
    :func:`rbench.run.objective.known_inlier_fit`; ``objective``: the preset method's
    own objective there (None: the method has none)."""

    strain: float
    kept: int
    objective: float | None = None
    outside: int = 0


def bent(a: Answer, b: Answer) -> bool:
    """``a`` strains the known inliers (odometry, priors) more than
    :data:`JUDGE_STRAIN_FACTOR` times as much as ``b`` while ``b`` keeps at least
    :data:`JUDGE_KEEP_SHARE` of the loop closures ``a`` keeps.  Both are ratios, so the
    test does not depend on how the dataset scales its information matrices."""
    return a.strain > JUDGE_STRAIN_FACTOR * b.strain and b.kept >= JUDGE_KEEP_SHARE * a.kept


def near(a: Answer, b: Answer) -> bool:
    """``a`` and ``b`` keep nearly as many loop closures: the fewer is at least
    :data:`JUDGE_KEEP_SHARE` of the more."""
    return min(a.kept, b.kept) >= JUDGE_KEEP_SHARE * max(a.kept, b.kept)


def doubts(preset: Answer, fallback: Answer) -> bool:
    """The preset's answer puts known inliers outside the gate and the fallback's puts none
    there: the robust start is in doubt, and the second opinion is asked (module doc).
    Only as doubt, never as a rule of :func:`loses`: a fallback that dropped true loop
    closures relaxes the odometry too, so the objective, with the second opinion beside
    it, decides.  Zero is where every standard dataset's clean optimum is (torus3D's
    has 20 odometry edges outside: there, as wherever the fallback's answer has some,
    no doubt is raised); a doubt raised by noise costs the second opinion's solve, not
    the answer."""
    return preset.outside > 0 and fallback.outside == 0


def loses(a: Answer, b: Answer) -> bool:
    """``a`` gives way to ``b``: it is :func:`bent` relative to ``b``, or the two keep
    clearly different numbers of loop closures (not :func:`near`) and ``b`` has the lower
    objective.  Why the objective only then: between answers a few loop closures apart
    it is no judge (GNC-TLS's objective prefers an answer that accepted one outlier and
    bent the odometry 0.75 % to X*, M3500 50 % random, seed 0); between answers far apart
    it counts the loop closures one of them dropped (DCS keeping 51 of CSAIL's 128 true
    ones) or accepted."""
    if bent(a, b):
        return True
    return not near(a, b) and a.objective is not None and b.objective is not None \
        and b.objective < a.objective


def choose(answers: list[Answer]) -> int:
    """The index of the answer the guard keeps (module doc): the earliest that gives way
    (:func:`loses`) to no other -- or the earliest, if every one does."""
    if not answers:
        raise ValueError("no answer to choose from")
    for i, a in enumerate(answers):
        if not any(loses(a, b) for j, b in enumerate(answers) if j != i):
            return i
    return 0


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
    #: the method also run from the file's guess when the robust start is in doubt
    second_opinion: str | None = None


PRESETS: dict[str, Preset] = {p.name: p for p in (
    Preset("robust-start", "gnc-tls-fast-gate", "robust-chordal",
           "GNC-TLS (fast schedule, gated first control parameter) from the robust chordal "
           "initial guess, guarded: where the file's own initial guess has the lower TLS "
           "objective (perceptual aliasing pulls the chordal rotations), dcs from the "
           "file's guess instead; its answer weighed against dcs's from the file's guess "
           "(and, where a guard doubts the robust start, gnc-tls's too) by the "
           "odometry's strain and the TLS objective -- BENCHMARKS.md, \"Guarded robust "
           "start\"",
           fallback="dcs", second_opinion="gnc-tls"),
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
    """Why ``adapter`` cannot run the preset ``name``'s other branches (its ``fallback``,
    its ``second_opinion``; None: it can, or ``name`` is no guarded preset): the preset
    is then unsupported there, since its guards may pick any branch."""
    from rbench.robust.methods import MethodSpec

    p = PRESETS.get(name) if name else None
    if p is None or p.fallback is None:
        return None
    for what, method in (("fallback", p.fallback), ("second opinion", p.second_opinion)):
        ok = True if method is None else adapter.supports(MethodSpec.parse(method))
        if ok is not True:
            return f"its {what} {method} (a branch of its guards): {ok}"
    return None

"""Presets: a method together with the initial guess it is meant to start from, under one
name (``--method robust-start``, ``methods = [{name = "robust-start"}]``,
``rbench.api.preset_spec``).

A preset is not a new algorithm: it expands to a method name and an ``init``, and a run of it
is exactly the run of its expansion -- the record keeps the expansion (``spec.method``,
``spec.options.initial``) and adds the preset's name (``spec.preset``), which is the label
tables, plots and baselines show.  Asking for a preset together with a conflicting
initial guess or GNC option is a user error, never a silent override.

A guarded preset (``fallback`` set) does not trust its start blindly: a run solves its
method from its ``init`` and its ``fallback`` from the file's own initial guess, and keeps
the answer the ``judge`` method's objective (:func:`rbench.run.spec.objective`) scores
lower -- its own unless the fallback's is lower by more than 1e-6 relatively
(:func:`rbench.run.spec.guarded`).  Why: identity outliers near the trajectory (perceptual
aliasing, the riSAM models) pull the robust chordal rotations, so that start can be worse
than the file's, and the gated GNC then trusts it (issue 27).  For ``robust-start`` the
fallback and the judge are ``dcs`` (Φ = 1): TLS's own objective cannot judge, since on
INTEL-sesync at 50 % random or grouped outliers it scores GNC's answer, 0.2-1.5 m off,
*below* the clean optimum X*, while DCS's objective scores the answer nearer X* lower there
(BENCHMARKS.md "Guarded robust start").  So the preset is never worse than ``dcs`` by more
than what DCS's own objective cannot tell apart.  The record states the branch:
``extra.start`` (the init of the kept answer), ``extra.guard_judge``,
``extra.guard_objective_init`` / ``extra.guard_objective_file`` (the judge at both
answers), ``extra.fallback`` (when the fallback's answer was kept) and the adapter's own
account of the kept solve (``extra.gnc_mu0``, ...); solver time and iterations are both
solves'.
"""
from __future__ import annotations

import dataclasses

from rbench.errors import ConfigError


@dataclasses.dataclass(frozen=True)
class Preset:
    """``name`` = ``method`` (a method name, :meth:`rbench.robust.methods.MethodSpec.parse`)
    started from ``init`` (an :class:`rbench.init.strategies.InitSpec` text); ``about``
    says what it is for and where it was measured."""

    name: str
    method: str
    init: str
    about: str
    #: the method also run from the file's own initial guess (None: unguarded) ...
    fallback: str | None = None
    #: ... and the method whose objective decides which answer is kept
    judge: str | None = None


PRESETS: dict[str, Preset] = {p.name: p for p in (
    Preset("robust-start", "gnc-tls-fast-gate", "robust-chordal",
           "GNC-TLS (fast schedule, gated first control parameter) from the robust chordal "
           "initial guess, guarded: DCS from the file's own initial guess too, keeping the "
           "answer DCS's objective scores lower (perceptual aliasing pulls the chordal "
           "rotations) -- BENCHMARKS.md, \"Guarded robust start\"",
           fallback="dcs", judge="dcs"),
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


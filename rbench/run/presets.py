"""Presets: a method together with the initial guess it is meant to start from, under one
name (``--method robust-start``, ``methods = [{name = "robust-start"}]``,
``rbench.api.preset_spec``).

A preset is not a new algorithm: it expands to a method name and an ``init``, and a run of it
is exactly the run of its expansion -- the record keeps the expansion (``spec.method``,
``spec.options.initial``) and adds the preset's name (``spec.preset``), which is the label
tables, plots and baselines show.  Asking for a preset together with a conflicting
initial guess or GNC option is a user error, never a silent override.

A guarded preset (``fallback`` set) does not trust its start blindly: the run compares its
``init`` with the file's own initial guess under the method's objective
(:func:`rbench.run.spec.objective`: TLS at the method's threshold for GNC-TLS) and starts
from the lower one; when the file's guess wins it runs ``fallback`` instead, at its own
defaults (:func:`rbench.run.spec.guarded`).  Why: identity outliers near the trajectory
(perceptual aliasing, the riSAM models) pull the robust chordal rotations, so that start
can be worse than the file's, and the gated GNC then trusts it (issue 27).  For
``robust-start`` the fallback is ``dcs`` (Φ = 1): from the file's guess GNC-TLS stops at
worse minima under aliasing (M3500 with close identity outliers at 50 %: the reference
``gnc-tls`` 12.9 m, the fast schedule 12.4 m from X*) where DCS reaches X* in 1 s.  The
guard judges starts, not answers: neither TLS nor DCS can judge answers -- TLS scores the
recipe's 0.2-1.5 m-off answers on INTEL at 50 % random / grouped outliers below X*, DCS
scores its own answer 1.35 m off X* below X* on M3500 at 50 % random (seed 0), where the
recipe reaches X* (BENCHMARKS.md "Guarded robust start").  The record states the branch:
``extra.start`` (the init used), ``extra.guard_objective_init`` /
``extra.guard_objective_file`` (the two objectives compared), ``extra.fallback`` (the
method run instead, when it was) and the adapter's own account (``extra.gnc_mu0``, ...).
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
    #: the method run when the file's own initial guess beats ``init`` (None: unguarded)
    fallback: str | None = None


PRESETS: dict[str, Preset] = {p.name: p for p in (
    Preset("robust-start", "gnc-tls-fast-gate", "robust-chordal",
           "GNC-TLS (fast schedule, gated first control parameter) from the robust chordal "
           "initial guess, guarded: where the file's own initial guess has the lower TLS "
           "objective (perceptual aliasing pulls the chordal rotations), dcs from the "
           "file's guess instead -- BENCHMARKS.md, \"Guarded robust start\"",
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


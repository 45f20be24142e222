"""Presets: a method together with the initial guess it is meant to start from, under one
name (``--method robust-start``, ``methods = [{name = "robust-start"}]``,
``rbench.api.preset_spec``).

A preset is not a new algorithm: it expands to a method name and an ``init``, and a run of it
is exactly the run of its expansion -- the record keeps the expansion (``spec.method``,
``spec.options.initial``) and adds the preset's name (``spec.preset``), which is the label
tables, plots and baselines show.  Asking for a preset together with a conflicting
initial guess or GNC option is a user error, never a silent override.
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


PRESETS: dict[str, Preset] = {p.name: p for p in (
    Preset("robust-start", "gnc-tls-fast-gate", "robust-chordal",
           "GNC-TLS (fast schedule, gated first control parameter) from the robust chordal "
           "initial guess: reaches the clean optimum at high random-outlier ratios where "
           "the odometry start fails; fooled by perceptual aliasing (identity outliers "
           "near the trajectory) -- BENCHMARKS.md, 'Robust start'"),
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

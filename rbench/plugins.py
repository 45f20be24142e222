"""rbench's plugins: the objects registered under the ``rbench.adapters`` entry-point group.

A plugin is mostly a back-end (:func:`rbench.solve.interface.discover` keeps those that implement
the adapter interface), and it may offer more than solves: initial-guess strategies that
need its library (:func:`initial_guesses`; rbench's GTSAM adapter offers ``lago``).  So
that any core module can ask "which plugin offers this", the loader lives here, below all
of them: it imports nothing of rbench, and core reaches the back-ends and their libraries
only through it.  Loading a plugin must not import its library (that happens when it is
asked to work); a plugin that fails to load is reported with the reason, never raised.
"""
from __future__ import annotations

import dataclasses
from importlib import metadata
from typing import Any

ENTRY_POINT_GROUP = "rbench.adapters"


@dataclasses.dataclass(frozen=True)
class Plugin:
    """One entry point: its ``name``, the distribution (``package``) that registers it, and
    the object it made (``obj``), or None with the reason (``error``)."""

    name: str
    package: str
    obj: Any | None
    error: str = ""


def load(entry_points=None) -> dict[str, Plugin]:
    """Every plugin of ``rbench.adapters`` (or of ``entry_points``), sorted by name: the
    entry point loaded, and called when it is a class or factory."""
    eps = entry_points if entry_points is not None else \
        metadata.entry_points(group=ENTRY_POINT_GROUP)
    out: dict[str, Plugin] = {}
    for ep in sorted(eps, key=lambda e: e.name):
        pkg = getattr(getattr(ep, "dist", None), "name", "") or ""
        try:
            factory = ep.load()
            obj = factory() if isinstance(factory, type) or callable(factory) else factory
        except Exception as exc:  # a broken plugin must not break rbench
            out[ep.name] = Plugin(ep.name, pkg, None, f"failed to load: {exc!r}")
            continue
        out[ep.name] = Plugin(ep.name, pkg, obj)
    return out


def initial_guesses(loaded: dict[str, Plugin] | None = None) -> dict[str, Plugin]:
    """``{strategy: the plugin that computes it}`` for the initial-guess strategies the
    plugins (``loaded``, default :func:`load`) declare: a plugin lists their names in
    ``initial_guesses`` and computes one with ``initial_guess(strategy, graph, use)`` --
    the poses (``graph.ids`` order) from the edges of the mask ``use``, a ConfigError when
    it cannot.  The first plugin by name offering a strategy computes it."""
    out: dict[str, Plugin] = {}
    for p in (load() if loaded is None else loaded).values():
        if p.obj is None or unavailable(p) is not None:
            continue
        for strategy in getattr(p.obj, "initial_guesses", ()):
            out.setdefault(strategy, p)
    return out


def unavailable(p: Plugin) -> str | None:
    """Why the loaded plugin ``p`` cannot work here (its ``available()``: a library it
    needs is missing), None when it can or says nothing.  Loading a plugin does not import
    its library, so a plugin that loaded may still be unusable."""
    check = getattr(p.obj, "available", None)
    if check is None:
        return None
    try:
        av = check()
    except Exception as exc:  # a broken plugin must not break rbench
        return f"{type(exc).__name__}: {exc}"
    return None if getattr(av, "ok", True) else str(getattr(av, "reason", "unavailable"))


def strategies(loaded: dict[str, Plugin] | None = None) -> dict[str, Plugin]:
    """``{strategy: the plugin that runs it}`` for the robust strategies plugins add (a new
    method without touching rbench): a plugin lists them in ``strategies``, a mapping of
    the strategy's name (also its method name, ``--method NAME``) to the canonical kernel
    it weighs edges with, and runs one with ``run_strategy(job, problem)`` -- rbench's
    :class:`rbench.solve.interface.Job` and the back-end's problem (its ``inner`` solve
    with fixed weights and ``x2`` residuals), returning an object with ``poses``,
    ``status``, ``iterations``, ``cost``, ``weights``, ``message``, ``log`` (and optionally
    ``extra``).  It runs on every back-end that declares the strategy ``outer-loop``, or,
    for a back-end that does not name it, on any back-end whose capabilities list
    ``"*"`` as outer-loop (one with an inner solve).  The first plugin by name wins."""
    out: dict[str, Plugin] = {}
    for p in (load() if loaded is None else loaded).values():
        for strategy in dict(getattr(p.obj, "strategies", None) or {}) if p.obj is not None \
                else ():
            out.setdefault(strategy, p)
    return out

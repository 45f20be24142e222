"""The one small interface every back-end implements, and plugin discovery.

An adapter turns ``(PoseGraph, MethodSpec, SolveOptions)`` into a :class:`SolveResult` and
does nothing else: no file I/O, no metrics, no storage.  Adapters are found through the
``rbench.adapters`` entry-point group (rbench's own included, so third-party adapters use the
same door; :mod:`rbench.plugins` loads them); loading an entry point must not import the
adapter's library -- that happens in ``available()``.
"""
from __future__ import annotations

import dataclasses
from typing import Any, Protocol, runtime_checkable

import numpy as np

from rbench import plugins
from rbench.errors import ConfigError, RbenchError
from rbench.robust.methods import MethodSpec
from rbench.graph.model import PoseGraph
from rbench.robust.status import IterationRecord, Status  # the interface hands both on to the back-ends

ENTRY_POINT_GROUP = plugins.ENTRY_POINT_GROUP


@dataclasses.dataclass(frozen=True)
class SolveOptions:
    """Options every adapter honours (where its library has the knob).

    Attributes
    ----------
    algorithm : {"lm", "gn"}
        Levenberg-Marquardt (default) or Gauss-Newton.
    max_iterations : int
        Cap on (inner) iterations.
    rel_cost_tol : float
        Stop when the relative cost decrease of an accepted step is below this.
    step_tol : float
        Stop when the step's infinity norm (tangent units: m, rad) is below this.
    timeout_s : float or None
        Wall-time limit of the solve, seconds; exceeded -> ``Status.TIMEOUT``.
    initial : str
        The initial guess, an :class:`rbench.init.strategies.InitSpec` text (``file``, the
        default: the graph's poses; ``odometry``, ``chordal``, ``ground-truth``, ...),
        stored in canonical form.  ``rbench.api`` computes it once per run and hands
        the adapter a graph whose poses are the guess.
    residual : {"log", "g2o"}
        Residual convention: rbench's ``Log(Z^-1 Xi^-1 Xj)`` or g2o's (plain SE(2)
        coordinates; SE(3) translation + quaternion vector part).
    linear_solver : {"auto", "cholmod", "scipy"}
        Sparse solver of the NumPy engine.
    """

    algorithm: str = "lm"
    max_iterations: int = 100
    rel_cost_tol: float = 1e-6
    step_tol: float = 1e-9
    timeout_s: float | None = None
    initial: str = "file"
    residual: str = "log"
    linear_solver: str = "auto"

    def __post_init__(self):
        from rbench.init.strategies import InitSpec

        object.__setattr__(self, "initial", InitSpec.parse(self.initial).label)
        choices = {"algorithm": ("lm", "gn"),
                   "residual": ("log", "g2o"), "linear_solver": ("auto", "cholmod", "scipy")}
        for field, allowed in choices.items():
            if getattr(self, field) not in allowed:
                raise ConfigError(f"{field} must be one of {', '.join(allowed)}, "
                                  f"got {getattr(self, field)!r}")
        if self.max_iterations < 1:
            raise ConfigError(f"max_iterations must be >= 1, got {self.max_iterations}")
        if self.timeout_s is not None and not 0 < self.timeout_s < float("inf"):
            raise ConfigError(f"timeout must be positive and finite (seconds), got "
                              f"{self.timeout_s}")
        for field in ("rel_cost_tol", "step_tol"):
            if not getattr(self, field) >= 0:
                raise ConfigError(f"{field} must be >= 0, got {getattr(self, field)}")


@dataclasses.dataclass(frozen=True)
class SolveResult:
    """What an adapter returns: plain arrays and numbers, ready to become a record."""

    poses: np.ndarray
    status: Status
    iterations: int
    solver_time_s: float
    cost: float
    weights: np.ndarray | None = None
    message: str = ""
    log: tuple[IterationRecord, ...] = ()
    extra: dict[str, Any] = dataclasses.field(default_factory=dict)


@dataclasses.dataclass(frozen=True)
class Availability:
    ok: bool
    reason: str = ""
    versions: dict[str, str] = dataclasses.field(default_factory=dict)


@runtime_checkable
class Adapter(Protocol):
    """A back-end.  ``name`` is what ``--adapter`` takes.  Optionally it also offers
    initial-guess strategies that need its library: their names in ``initial_guesses``,
    computed by ``initial_guess(strategy, graph, use)`` (:func:`rbench.plugins.initial_guesses`)."""

    name: str

    def available(self) -> Availability: ...

    def supports(self, method: MethodSpec) -> bool | str: ...

    def solve(self, graph: PoseGraph, method: MethodSpec, options: SolveOptions) -> SolveResult: ...


def start_poses(graph: PoseGraph, options: SolveOptions) -> np.ndarray:
    """The poses a solve starts from, per ``options.initial``
    (:func:`rbench.init.strategies.initial_poses`; ``file``: the graph's own).  Runs through
    :mod:`rbench.api` arrive with the guess already in ``graph.poses`` and ``file``."""
    if options.initial == "file":
        return np.asarray(graph.poses, dtype=float)
    from rbench.init.strategies import initial_poses

    return initial_poses(graph, options.initial).poses


class AdapterUnavailable(RbenchError):
    def __init__(self, adapter: str, reason: str):
        self.adapter, self.reason = adapter, reason
        super().__init__(f"adapter {adapter!r} is unavailable: {reason}")


#: a discovered adapter: ``obj`` None, with the reason in ``error``, when it is unusable
LoadedAdapter = plugins.Plugin


def discover(entry_points=None) -> dict[str, LoadedAdapter]:
    """All adapters registered under ``rbench.adapters`` (:func:`rbench.plugins.load`),
    sorted by name.  A plugin that fails to load or does not implement :class:`Adapter` is
    returned with ``obj=None`` and the reason, never raised."""
    out: dict[str, LoadedAdapter] = {}
    for name, p in plugins.load(entry_points).items():
        if p.obj is not None and not isinstance(p.obj, Adapter):
            p = LoadedAdapter(name, p.package, None, "does not implement rbench.solve.interface.Adapter")
        elif p.obj is not None and p.obj.name != name:
            p = LoadedAdapter(name, p.package, None,
                              f"entry point {name!r} names adapter {p.obj.name!r}")
        out[name] = p
    return out


def get_adapter(name: str, entry_points=None) -> Adapter:
    """The adapter called ``name``, checked to be available."""
    found = discover(entry_points)
    if name not in found:
        raise ConfigError(f"unknown adapter {name!r}; installed: {', '.join(found) or 'none'}")
    la = found[name]
    if la.obj is None:
        raise AdapterUnavailable(name, la.error)
    av = la.obj.available()
    if not av.ok:
        raise AdapterUnavailable(name, av.reason)
    return la.obj

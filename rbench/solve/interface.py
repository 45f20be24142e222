"""The one small interface every back-end implements, and plugin discovery.

An adapter declares what it can run (:class:`Capabilities`) and builds its library's
problem for a prepared :class:`Job` (:class:`Problem`: residuals, a solve with fixed
weights, the library's own robust solve); rbench's solve driver (:mod:`rbench.solve.driver`)
turns ``(PoseGraph, MethodSpec, SolveOptions)`` into a :class:`SolveResult` with it.  An
adapter does nothing else: no file I/O, no metrics, no storage.  Adapters are found through the
``rbench.adapters`` entry-point group (rbench's own included, so third-party adapters use the
same door; :mod:`rbench.plugins` loads them); loading an entry point must not import the
adapter's library -- that happens in ``available()``.
"""
from __future__ import annotations

import dataclasses
import time
from typing import Any, Callable, Mapping, Protocol, runtime_checkable

import numpy as np

from rbench import plugins
from rbench.errors import ConfigError, RbenchError
from rbench.robust.methods import MethodSpec
from rbench.graph.model import PoseGraph
from rbench.robust.status import IterationRecord, Status  # the interface hands both on to the back-ends

ENTRY_POINT_GROUP = plugins.ENTRY_POINT_GROUP


#: the :class:`SolveOptions` a back-end has only where its library has the knob; None in
#: SolveOptions means "the back-end's own" (:attr:`Capabilities.options`)
BACKEND_OPTIONS = ("step_tol", "residual", "linear_solver")


@dataclasses.dataclass(frozen=True)
class SolveOptions:
    """What a solve is asked to do.  ``algorithm``, ``max_iterations``, ``rel_cost_tol``,
    ``timeout_s`` and ``initial`` every back-end honours; the :data:`BACKEND_OPTIONS`
    (``step_tol``, ``residual``, ``linear_solver``) only where its library has the knob:
    None (the default) is "the back-end's own", which :func:`rbench.solve.driver.resolve`
    replaces by what the back-end declares it runs (:attr:`Capabilities.options`; None
    again where it has no such knob), and a value given for a knob the back-end does not
    have is refused -- so a record's options say what ran.

    Attributes
    ----------
    algorithm : {"lm", "gn"}
        Levenberg-Marquardt (default) or Gauss-Newton.
    max_iterations : int
        Cap on (inner) iterations.
    rel_cost_tol : float
        Stop when the relative cost decrease of an accepted step is below this.
    step_tol : float or None
        Stop when the step's infinity norm (tangent units: m, rad) is below this (NumPy
        engine: 1e-9; Ceres: its ``parameter_tolerance``, relative; GTSAM and g2o have no
        step test).
    timeout_s : float or None
        Wall-time limit of the solve, seconds; exceeded -> ``Status.TIMEOUT``.
    initial : str
        The initial guess, an :class:`rbench.init.strategies.InitSpec` text (``file``, the
        default: the graph's poses; ``odometry``, ``chordal``, ``ground-truth``, ...),
        stored in canonical form.  ``rbench.api`` computes it once per run and hands
        the adapter a graph whose poses are the guess.
    residual : {"log", "g2o"} or None
        Residual convention: rbench's ``Log(Z^-1 Xi^-1 Xj)`` or g2o's (plain SE(2)
        coordinates; SE(3) translation + quaternion vector part).  The back-end's own:
        ``log`` (NumPy, GTSAM, Ceres), ``g2o`` (g2o).
    linear_solver : {"auto", "cholmod", "scipy"} or None
        Sparse solver of the NumPy engine (its own: ``auto``); no other back-end has it.
    """

    algorithm: str = "lm"
    max_iterations: int = 100
    rel_cost_tol: float = 1e-6
    step_tol: float | None = None
    timeout_s: float | None = None
    initial: str = "file"
    residual: str | None = None
    linear_solver: str | None = None

    def __post_init__(self):
        from rbench.init.strategies import InitSpec

        object.__setattr__(self, "initial", InitSpec.parse(self.initial).label)
        choices = {"algorithm": ("lm", "gn"),
                   "residual": ("log", "g2o"), "linear_solver": ("auto", "cholmod", "scipy")}
        for field, allowed in choices.items():
            if getattr(self, field) not in allowed and not (
                    field in BACKEND_OPTIONS and getattr(self, field) is None):
                raise ConfigError(f"{field} must be one of {', '.join(allowed)}, "
                                  f"got {getattr(self, field)!r}")
        if self.max_iterations < 1:
            raise ConfigError(f"max_iterations must be >= 1, got {self.max_iterations}")
        if self.timeout_s is not None and not 0 < self.timeout_s < float("inf"):
            raise ConfigError(f"timeout must be positive and finite (seconds), got "
                              f"{self.timeout_s}")
        for field in ("rel_cost_tol", "step_tol"):
            if getattr(self, field) is not None and not getattr(self, field) >= 0:
                raise ConfigError(f"{field} must be >= 0, got {getattr(self, field)}")


#: the keys of a back-end's account of the solver options it ran (:func:`solver_account`)
ACCOUNT_KEYS = ("algorithm", "max_iterations", "rel_cost_tol", "step_tol", "residual",
                "linear_solver")


def solver_account(*, algorithm: str, max_iterations: int, rel_cost_tol: float,
                   step_tol: float | None, residual: str, linear_solver: str) -> dict:
    """A back-end's own account of the solver options it ran, for a result's ``extra``:
    read back from the library's own parameter objects where it can be asked, else what
    the adapter handed it -- never copied from :class:`SolveOptions` unseen, so that a
    record can be checked to say what ran (``tests/test_options_honoured.py``).  Each key
    is the :class:`SolveOptions` field of that name as the back-end applied it: ``step_tol``
    None where it has no step test; ``linear_solver`` the solver it used (the NumPy
    engine's back-end, ``cholmod`` or ``scipy``, for ``auto``; the library's own where it
    has no such option).  Every key is required (:data:`ACCOUNT_KEYS`)."""
    return {"algorithm": algorithm, "max_iterations": int(max_iterations),
            "rel_cost_tol": float(rel_cost_tol),
            "step_tol": None if step_tol is None else float(step_tol), "residual": residual,
            "linear_solver": linear_solver}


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
    #: PCM's :class:`~rbench.robust.pcm.PcmResult` of a ``pcm+`` method (else None)
    prefilter: Any = None


@dataclasses.dataclass(frozen=True)
class Availability:
    ok: bool
    reason: str = ""
    versions: dict[str, str] = dataclasses.field(default_factory=dict)


#: how a back-end runs a strategy (:class:`Support`)
NATIVE, OUTER_LOOP, UNSUPPORTED = "native", "outer-loop", "unsupported"


@dataclasses.dataclass(frozen=True)
class Support:
    """How a back-end runs one strategy: ``native`` (the library's own solve of the whole
    method, :meth:`Problem.native`), ``outer-loop`` (rbench's outer loop around the
    library's solve with fixed per-edge weights, :meth:`Problem.inner`) or ``unsupported``
    (``note`` says why)."""

    how: str
    note: str = ""

    def __post_init__(self):
        if self.how not in (NATIVE, OUTER_LOOP, UNSUPPORTED):
            raise ValueError(f"Support.how must be native, outer-loop or unsupported, "
                             f"got {self.how!r}")


@dataclasses.dataclass(frozen=True)
class Capabilities:
    """What a back-end can run, declared by the back-end itself (core never decides it
    from the library's name).  :func:`rbench.solve.driver.refusal` reads it to accept or
    refuse a method once, before any solve.

    Attributes
    ----------
    strategies : mapping of strategy -> Support
        Every strategy (:data:`rbench.robust.methods.STRATEGIES`, a plugin's too) the
        back-end runs, and how; a strategy it does not list is unsupported.
    kernel : callable or None
        ``kernel(Kernel) -> LibraryKernel``: an IRLS kernel in the library's own units
        (:mod:`rbench.robust.mapping`); a row whose origin is ``unsupported`` refuses the
        kernel with its note.  None: the back-end runs rbench's canonical kernels as they
        are (the NumPy engine).
    gnc : callable or None
        ``gnc(Kernel) -> LibraryGnc`` for a back-end whose GNC is native (GTSAM's
        ``GncLMOptimizer``): what its library is given.
    algorithms, residuals : tuple of str
        The ``SolveOptions.algorithm`` / ``residual`` values it honours; the refusal's
        text is ``refusals["algorithm"]`` / ``refusals["residual"]``, else a generic one.
    refuse : callable or None
        ``refuse(method, options) -> str | None``: refusals that depend on more than the
        strategy (e.g. GTSAM's GNC computes its own first control parameter).
    options : mapping, or callable ``options(method) -> mapping``
        The :data:`BACKEND_OPTIONS` the back-end honours (for ``method``), each with the
        value it runs when the user gives none: e.g. the NumPy engine ``{"step_tol": 1e-9,
        "residual": "log", "linear_solver": "auto"}``.  An option it does not list it
        does not have: the record says None, and a value given is refused with
        ``refusals[field]`` (else a generic reason).
    """

    strategies: Mapping[str, Support]
    kernel: Callable[[Any], Any] | None = None
    gnc: Callable[[Any], Any] | None = None
    algorithms: tuple[str, ...] = ("lm", "gn")
    residuals: tuple[str, ...] = ("log",)
    refusals: Mapping[str, str] = dataclasses.field(default_factory=dict)
    refuse: Callable[[Any, Any], str | None] | None = None
    options: Mapping[str, Any] | Callable[[Any], Mapping[str, Any]] = \
        dataclasses.field(default_factory=lambda: {"residual": "log"})

    def own_options(self, method) -> Mapping[str, Any]:
        """:attr:`options` for ``method``: the back-end's own value of each
        :data:`BACKEND_OPTIONS` knob it has."""
        return self.options(method) if callable(self.options) else self.options

    def support(self, strategy: str) -> Support:
        """How ``strategy`` runs here: as listed; a plugin's strategy the back-end does not
        name as ``"*"`` says (every back-end with an inner solve lists ``"*"``: outer-loop);
        otherwise unsupported."""
        from rbench.robust.methods import STRATEGIES

        if strategy in self.strategies:
            return self.strategies[strategy]
        if strategy not in STRATEGIES and "*" in self.strategies:
            return self.strategies["*"]
        return Support(UNSUPPORTED, "")


#: ``on_step(iteration, cost, damping, outer=None)``: one iteration of a library's solve
#: -- its number within that solve (from 1), the solve's cost after it (½ convention), LM's
#: lambda (0 for Gauss-Newton, NaN when the library does not expose it) and, for a library's
#: own loop of solves (GTSAM's ``GncLMOptimizer``), which solve of that loop it is (from 1)
OnStep = Callable[..., None]


@dataclasses.dataclass
class Job:
    """One solve as the driver prepared it, handed to :meth:`Adapter.problem`: the graph
    (its poses are the start), the method and options (validated), the edges the method
    robustifies, the canonical kernel, ``mapped`` (the kernel, or for native GNC the GNC
    row, in the library's units; None for a canonical back-end), the strategy's
    :class:`Support` and the deadline (``time.perf_counter()`` seconds; None: no limit),
    counted from ``t0``.  ``on_step``, when the driver sets it (someone watches the solve),
    is what the library's solve calls after each of its iterations (:data:`OnStep`); an
    adapter does no I/O, and one that cannot see its library's iterations ignores it."""

    graph: PoseGraph
    method: MethodSpec
    options: SolveOptions
    robust: np.ndarray
    kernel: Any
    mapped: Any
    support: Support
    t0: float
    deadline: float | None
    on_step: "OnStep | None" = None

    @property
    def x0(self) -> np.ndarray:
        return np.asarray(self.graph.poses, dtype=float)

    def time_left(self) -> float | None:
        """Seconds to the deadline (None: no limit; may be <= 0)."""
        return None if self.deadline is None else self.deadline - time.perf_counter()


class Killed(RbenchError):
    """Raised by a back-end whose library was stopped for overrunning the time limit (a
    helper process killed): the driver records a ``timeout`` from the start poses, with
    this message, instead of a failure."""


@runtime_checkable
class Problem(Protocol):
    """One graph built in one library for one solve (:meth:`Adapter.problem`); a context
    manager, closed when the solve ends however it ends.

    ``x2(poses)``: the squared whitened residuals in the convention the library minimises.
    ``inner(x_from, w, cap)``: the library's solve with fixed per-edge weights ``w`` from
    ``x_from`` (at most ``cap`` iterations, None: the options' cap; under the job's
    deadline), a :class:`rbench.robust.gnc.Inner` -- what every ``outer-loop`` strategy
    drives.  ``native()``: the job's method the library's own way (``native``
    strategies), a :class:`SolveResult`.  ``solver_time_s``: the library's solve time so
    far.  ``extra``: what every result of this problem records (residual convention,
    linear solver, ...), read when the solve has ended; rbench's own back-ends include
    their account of the options they ran (:func:`solver_account`)."""

    extra: dict

    def x2(self, poses: np.ndarray) -> np.ndarray: ...

    def inner(self, x_from: np.ndarray, w: np.ndarray, cap: int | None): ...

    def native(self) -> SolveResult: ...

    @property
    def solver_time_s(self) -> float: ...

    def __enter__(self): ...

    def __exit__(self, *exc): ...


@runtime_checkable
class Adapter(Protocol):
    """A back-end.  ``name`` is what ``--adapter`` takes.  It declares what it can run
    (:meth:`capabilities`) and builds its library's problem for a prepared :class:`Job`
    (:meth:`problem`); rbench's one solve driver (:mod:`rbench.solve.driver`) does the
    rest, and :class:`rbench.solve.backend.Backend` gives it ``supports`` and ``solve``.
    Optionally it also offers initial-guess strategies that need its library: their
    names in ``initial_guesses``, computed by ``initial_guess(strategy, graph, use)``
    (:func:`rbench.plugins.initial_guesses`)."""

    name: str

    def available(self) -> Availability: ...

    def capabilities(self) -> Capabilities: ...

    def problem(self, job: Job) -> Problem: ...

    def supports(self, method: MethodSpec, options: SolveOptions | None = None) -> bool | str: ...

    def solve(self, graph: PoseGraph, method: MethodSpec, options: SolveOptions) -> SolveResult: ...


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

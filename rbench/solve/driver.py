"""The one solve pipeline: ``(adapter, PoseGraph, MethodSpec, SolveOptions) -> SolveResult``.

Every solve of every back-end runs through :func:`solve`, which does once what each
adapter used to do for itself:

1. **validates** the method and options against the adapter's own
   :class:`~rbench.solve.interface.Capabilities` (:func:`refusal`; an option or method the
   back-end cannot honour is refused with the reason, never replaced; so is a loop field the
   method's strategy does not read, :func:`unused_field`) and fills in the options left to
   the back-end with what it runs (:func:`resolve`);
2. sets the **deadline** (``options.timeout_s`` from the start of the call);
3. takes the **start poses** from the graph (``options.init`` other than ``file`` is
   computed here, once; runs through :mod:`rbench.api` arrive with it computed);
4. builds the **robust mask** and the canonical **kernel** once, and maps it once into
   the library's units (:mod:`rbench.robust.mapping`, through the adapter's declared
   ``Capabilities.kernel`` / ``gnc``);
5. runs PCM's **pre-filter** for ``pcm+`` methods (:mod:`rbench.robust.pcm`) and the
   inner method on the loop closures it keeps;
6. **dispatches the strategy**: a ``native`` one is the library's own solve
   (:meth:`Problem.native`); an ``outer-loop`` one is rbench's loop --
   :func:`rbench.robust.gnc.run` (GNC-TLS / GNC-GM, every schedule),
   :func:`rbench.robust.adaptive.run` (adaptive-barron, gnc-barron) or a plugin's
   (:func:`rbench.plugins.strategies`) -- around the library's solve with fixed weights
   (:meth:`Problem.inner`, every capped solve held to ``max_iterations`` too) and its
   residuals (:meth:`Problem.x2`); the result's ``extra`` adds the loop's account of its
   settings (:func:`rbench.robust.gnc.settings`, :func:`rbench.robust.adaptive.settings`) to
   the back-end's of its solver (:func:`rbench.solve.interface.solver_account`).

An adapter supplies only what its library does (:class:`~rbench.solve.interface.Adapter`).
"""
from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from rbench import plugins
from rbench.errors import ConfigError
from rbench.robust import adaptive, gnc, mapping, switchable
from rbench.robust.methods import STRATEGIES, MethodSpec
from rbench.solve.interface import (BACKEND_OPTIONS, NATIVE, OUTER_LOOP, UNSUPPORTED, Adapter,
                                    Job, Killed, SolveOptions, SolveResult, Status)

#: strategies whose loop is rbench's (``outer-loop``): strategy -> the loop
OUTER_LOOPS = {"gnc": "gnc", **{s: "adaptive" for s in adaptive.STRATEGIES}}


def refusal(adapter: Adapter, method: MethodSpec,
            options: SolveOptions | None = None) -> str | None:
    """Why ``adapter`` cannot run ``method`` (with ``options``, when given), or None: the
    one check every door asks (the method's own fields, :func:`unused_field`, then the
    adapter's declared capabilities, nothing else)."""
    method = method.inner
    caps = adapter.capabilities()
    try:
        kernel = method.make_kernel(3)
    except ConfigError as exc:
        return str(exc)
    unused = unused_field(method)
    if unused:
        return unused
    sup = caps.support(method.strategy)
    if sup.how == UNSUPPORTED:
        return sup.note or f"{adapter.name} has no {method.strategy} implementation in rbench"
    if sup.how == OUTER_LOOP and method.strategy not in OUTER_LOOPS \
            and method.strategy not in plugins.strategies():
        return f"{adapter.name}: strategy {method.strategy!r} has no rbench outer loop"
    if method.strategy == "irls" and caps.kernel is not None:
        m = caps.kernel(kernel)
        if not m.supported:
            return f"{adapter.name} cannot run {method.kernel}: {m.note}"
    if caps.refuse is not None:
        why = caps.refuse(method, options)
        if why:
            return why
    if options is not None:
        return _option_refusal(adapter.name, caps, method, options)
    return None


#: the :class:`~rbench.robust.methods.MethodSpec` fields only an outer loop reads
LOOP_FIELDS = ("gnc_schedule", "gnc_mu0", "gnc_step", "gnc_max_outer", "gnc_inner_iterations",
               "gnc_inner_tol")


def loop_fields(method: MethodSpec) -> tuple[str, ...] | None:
    """The :data:`LOOP_FIELDS` ``method``'s strategy reads (GNC: its schedule's,
    :data:`rbench.robust.gnc.SCHEDULE_FIELDS`; adaptive: :data:`rbench.robust.adaptive.FIELDS`;
    none for IRLS and the switch models); None for a plugin's strategy (its own)."""
    s = method.strategy
    if s == "gnc":
        return ("gnc_schedule", *gnc.SCHEDULE_FIELDS[method.gnc_schedule])
    if s in adaptive.STRATEGIES:
        return adaptive.FIELDS[s]
    if s in STRATEGIES:        # rbench's own without a loop: no plugin scan (a sweep asks
        return ()              # thousands of times, and each scan reads every package's metadata)
    return None if s in plugins.strategies() else ()


def unused_field(method: MethodSpec) -> str | None:
    """Why ``method`` cannot run as given: a loop field set (not its default) that its
    strategy or schedule does not read -- accepted, it would be ignored on every adapter."""
    used = loop_fields(method)
    if used is None:
        return None
    defaults = {f.name: f.default for f in dataclasses.fields(MethodSpec)}
    for field in LOOP_FIELDS:
        value = getattr(method, field)
        if field not in used and value != defaults[field]:
            return (f"{method.label} does not use {field} (given {value!r}, every adapter "
                    f"would ignore it): {_reads(method, used)}; leave it unset")
    return None


def _reads(method: MethodSpec, used: tuple[str, ...]) -> str:
    """What ``method``'s loop reads, for :func:`unused_field`'s message."""
    what = ", ".join(f for f in used if f != "gnc_schedule") or "none of the GNC fields"
    if method.strategy == "gnc":
        return f"the {method.gnc_schedule} schedule reads {what}"
    return f"{method.strategy} reads {what}"


def _option_refusal(name: str, caps, method: MethodSpec, options: SolveOptions) -> str | None:
    """Why the back-end cannot honour ``options`` for ``method`` (None: it can)."""
    own = caps.own_options(method)
    for field in BACKEND_OPTIONS:
        if getattr(options, field) is not None and field not in own:
            return caps.refusals.get(field) or (
                f"{name} has no {field} option (leave it unset: the record then says "
                f"null){'' if method.strategy == 'irls' else f' for {method.label}'}")
    for field, allowed in (("algorithm", caps.algorithms), ("residual", caps.residuals)):
        value = getattr(options, field)
        if value is not None and value not in allowed:
            return caps.refusals.get(field) or (
                f"{name} does not run {field}={value!r} (it runs {', '.join(allowed)})")
    return None


def own_residual(adapter: Adapter) -> str:
    """The residual convention ``adapter``'s library minimises when none is asked for
    (``"log"`` or ``"g2o"``), as it declares it (``Capabilities.options``): what the NumPy
    engine is run in to compare with it (:mod:`rbench.graph.crosscheck`)."""
    return adapter.capabilities().own_options(MethodSpec("l2")).get("residual") or "log"


def resolve(adapter: Adapter, method: MethodSpec, options: SolveOptions) -> SolveOptions:
    """``options`` as ``adapter`` runs them for ``method``: each
    :data:`~rbench.solve.interface.BACKEND_OPTIONS` knob left None gets the back-end's own
    value (:meth:`~rbench.solve.interface.Capabilities.own_options`; None where it has no
    such knob).  What a record stores, so its spec says what ran; idempotent.  Raises
    :class:`~rbench.errors.ConfigError` for a value the back-end cannot honour."""
    caps = adapter.capabilities()
    why = _option_refusal(adapter.name, caps, method.inner, options)
    if why:
        raise ConfigError(why)
    return _filled(caps, method, options)


def _filled(caps, method: MethodSpec, options: SolveOptions) -> SolveOptions:
    """:func:`resolve` once the options are known to be honoured."""
    own = caps.own_options(method.inner)
    return dataclasses.replace(options, **{f: own.get(f) for f in BACKEND_OPTIONS
                                          if getattr(options, f) is None})


def rebase(adapter: Adapter, options: SolveOptions, was: MethodSpec,
           method: MethodSpec) -> SolveOptions:
    """``options`` resolved for ``was`` (:func:`resolve`), resolved for ``method``
    instead: each back-end option that holds ``was``'s own value takes ``method``'s own
    (a guarded preset's fallback, :func:`rbench.run.spec.guarded`); a value the user set
    stays."""
    caps = adapter.capabilities()
    old, new = caps.own_options(was.inner), caps.own_options(method.inner)
    return dataclasses.replace(options, **{f: new.get(f) for f in BACKEND_OPTIONS
                                          if getattr(options, f) == old.get(f)})


def solve(adapter: Adapter, graph, method: MethodSpec, options: SolveOptions,
          on_iteration=None) -> SolveResult:
    """Solve ``graph`` with ``method`` on ``adapter`` (module doc).  Raises
    :class:`~rbench.errors.ConfigError` when the adapter cannot honour the request.
    ``on_iteration(text)``, if given, is told where the solve stands after each iteration
    the library reports and after each inner solve of an outer loop (:class:`Reporter`:
    what a user watching a long run wants)."""
    if method.prefilter is not None:
        return _prefiltered(adapter, graph, method, options, on_iteration)
    job = prepare(adapter, graph, method, options)
    t0 = job.t0
    call = getattr(job.mapped, "call", None)
    reporter = None
    if on_iteration is not None:
        reporter = Reporter(on_iteration, job.robust)
        job.on_step = reporter.step
    prob = adapter.problem(job)
    try:
        with prob:
            res = prob.native() if job.support.how == NATIVE else _outer(job, prob, reporter)
    except Killed as exc:
        return SolveResult(poses=job.x0, status=Status.TIMEOUT, iterations=0,
                           solver_time_s=time.perf_counter() - t0, cost=math.nan,
                           weights=None, message=str(exc),
                           extra=_extra({}, prob.extra, call))
    status, message = res.status, res.message
    if not math.isfinite(res.cost) and status in (Status.CONVERGED, Status.MAX_ITERATIONS):
        status, message = Status.DIVERGED, f"the cost is not finite ({message})"
    return dataclasses.replace(res, status=status, message=message,
                               extra=_extra(res.extra, prob.extra, call))


def prepare(adapter: Adapter, graph, method: MethodSpec, options: SolveOptions) -> Job:
    """Steps 1-4 of the module doc: the :class:`~rbench.solve.interface.Job` the adapter's
    :meth:`~rbench.solve.interface.Adapter.problem` is given (what :func:`solve` runs;
    public so that a test or benchmark can see what a back-end is handed).  Raises
    :class:`~rbench.errors.ConfigError` when the adapter cannot honour the request."""
    why = refusal(adapter, method, options)       # the options' refusal included
    if why:
        raise ConfigError(why)
    t0 = time.perf_counter()
    deadline = None if options.timeout_s is None else t0 + options.timeout_s
    caps = adapter.capabilities()
    graph, options = _start(graph, _filled(caps, method, options))
    support = caps.support(method.strategy)
    kernel = method.make_kernel(graph.tangent_dim)
    return Job(graph, method, options, method.robust_mask(graph), kernel,
               _mapped(adapter, caps, method, kernel, graph, support.how), support, t0,
               deadline)


def _extra(own: dict, problem: dict, call) -> dict:
    """A result's ``extra``: the problem's, then the solve's own; ``library_call`` the
    mapped call unless the solve names its own."""
    out = {**problem, **own}
    if call is not None:
        out.setdefault("library_call", call)
    return out


def _start(graph, options: SolveOptions):
    """The graph with its poses at the start (``options.initial``, computed here once when
    it is not ``file``) and the options saying ``file``."""
    if options.initial == "file":
        return graph, options
    from rbench.init.strategies import initial_poses

    start = initial_poses(graph, options.initial).poses
    return graph.replace(poses=start), dataclasses.replace(options, initial="file")


def _mapped(adapter: Adapter, caps, method: MethodSpec, kernel, graph, how: str):
    """What the library is given, mapped once: the IRLS kernel in its units, GNC's row
    (native or rbench's loop), adaptive Barron's row, the switches' parameters, the
    max-mixture null scales."""
    s = method.strategy
    if s == "irls":
        return None if caps.kernel is None else caps.kernel(kernel)
    if s == "gnc":                 # a native GNC without a mapping takes rbench's threshold
        if how == NATIVE and caps.gnc is not None:
            return caps.gnc(kernel)
        return mapping.outer_loop_gnc(kernel, adapter.name)
    if s in adaptive.STRATEGIES:
        return mapping.outer_loop_adaptive(kernel, adapter.name)
    if s in switchable.SC_STRATEGIES:
        return switchable.switch_parameters(method, graph)
    if s == switchable.MM_STRATEGY:
        return switchable.mm_null_scale(method, graph)
    return None


def _outer(job: Job, prob, reporter: "Reporter | None" = None) -> SolveResult:
    """An ``outer-loop`` strategy: rbench's loop around ``prob.inner``."""
    m, x0 = job.method, job.x0
    loop = OUTER_LOOPS.get(m.strategy)
    inner = _capped(prob.inner, job.options.max_iterations)
    if reporter is not None:
        inner = reporter.wrap(inner, prob.x2)
    if loop == "gnc":
        out = gnc.run(job.mapped.loss, job.mapped.threshold ** 2, job.robust, x0, inner,
                      prob.x2, m)
        extra = {"gnc_outer_iterations": out.outer_iterations, "gnc_mu_final": out.mu,
                 **gnc.settings(m)}
        if out.first_solve is not None:     # flat: a record keeps scalars only
            extra.update({f"gnc_first_{k}": v for k, v in out.first_solve.items()})
    elif loop == "adaptive":
        out = adaptive.run(m, float(job.kernel.threshold), job.graph.tangent_dim, job.robust,
                           x0, inner, prob.x2)
        extra = {**out.extra(), **adaptive.settings(m)}
    else:
        out = plugins.strategies()[m.strategy].obj.run_strategy(job, prob)
        extra = dict(getattr(out, "extra", None) or {})
    return SolveResult(poses=out.poses, status=out.status, iterations=out.iterations,
                       solver_time_s=prob.solver_time_s, cost=float(out.cost),
                       weights=out.weights, message=out.message, log=tuple(out.log),
                       extra=extra if isinstance(extra, dict) else {})


def _capped(inner, max_iterations: int):
    """``inner`` with every capped solve also held to ``max_iterations`` (the options' cap
    on every inner solve, as :class:`~rbench.solve.interface.SolveOptions` says; a loop's
    own count, e.g. ``gnc_inner_iterations``, may only be smaller)."""
    def solve(x_from, w, cap):
        return inner(x_from, w, None if cap is None else min(int(cap), max_iterations))
    return solve


class Reporter:
    """Where a solve stands, told to ``on_iteration(text)``: after each iteration of the
    library's solve (:meth:`step`, the job's ``on_step``: ``iteration 12, cost 5.36e+07,
    lambda 1e-05``) and, in an outer loop (:meth:`wrap`), with the outer iteration (the
    count of inner solves) and the loop closures its weights keep (w >= 0.5, as precision
    and recall count them) during each inner solve, and after it the inner iterations so
    far and the weighted cost ``½ Σ w x²`` at its answer.  A library's own loop of solves
    (GTSAM's ``GncLMOptimizer``) names the solve (``outer``) but not its weights."""

    def __init__(self, on_iteration, robust: np.ndarray):
        self.say = on_iteration
        self.robust = np.asarray(robust, bool)
        self.loops = int(self.robust.sum())
        self.outer, self.inner, self.kept = 0, 0, None

    def step(self, iteration: int, cost: float, damping: float = 0.0,
             outer: int | None = None) -> None:
        """One iteration of the library's solve (:data:`~rbench.solve.interface.OnStep`)."""
        at = f"iteration {iteration}, cost {cost:.6g}"
        if damping and math.isfinite(damping):
            at += f", lambda {damping:.3g}"
        if outer is not None:
            at = f"outer iteration {outer}, inner {at}"
        elif self.kept is not None:
            at = (f"outer iteration {self.outer + 1}, inner {at}, {self.kept} of "
                  f"{self.loops} loop closures kept")
        self.say(at)

    def wrap(self, inner, x2):
        """``inner`` (an outer loop's solve with fixed weights) reporting as the class doc
        says."""
        def solve(x_from, w, cap):
            w = np.asarray(w, float)
            self.kept = int(np.count_nonzero(w[self.robust] >= 0.5))
            res = inner(x_from, w, cap)
            self.outer += 1
            self.inner += int(res.iterations)
            cost = 0.5 * float(np.sum(w * x2(res.poses)))
            self.say(f"outer iteration {self.outer}, {self.inner} inner, {self.kept} of "
                     f"{self.loops} loop closures kept, cost {cost:.6g}")
            return res
        return solve


# ------------------------------------------------------------------------------ PCM
def _prefiltered(adapter: Adapter, graph, method: MethodSpec,
                 options: SolveOptions, on_iteration=None) -> SolveResult:
    """``pcm+<method>``: PCM's consistent loop closures (:mod:`rbench.robust.pcm`), the
    inner method solved on them, and weights over the whole graph -- 0 for the loop
    closures PCM rejected, the inner method's (1 when it reports none, as plain least
    squares) for the rest; PCM's counts and step times in ``extra``, the
    :class:`~rbench.robust.pcm.PcmResult` as ``prefilter``."""
    from rbench.robust import pcm

    why = refusal(adapter, method.inner, options)
    if why:
        raise ConfigError(why)
    graph, options = _start(graph, options)
    pre = pcm.run(graph, method.pcm_params())
    result = solve(adapter, pcm.drop_rejected(graph, pre.keep), method.inner, options,
                   on_iteration)
    w = np.zeros(pre.keep.size)
    w[pre.keep] = 1.0 if result.weights is None else result.weights
    return dataclasses.replace(result, weights=w, extra={**result.extra, **pre.summary()},
                               prefilter=pre)

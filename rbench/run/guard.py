"""A guarded preset's two guards (:mod:`rbench.run.presets`, where the rules and their
reasons are): which start it solves from (:func:`start_guard`) and which answer it keeps
(:func:`answer_guard`), with the record's account of both.

They run inside :func:`rbench.run.spec.execute`, which hands them the file's own start as
a callable (``file_start() -> (graph, init fields)``) so that they need nothing above
them."""
from __future__ import annotations

import dataclasses
import time
from typing import Any, Callable

from rbench.errors import RbenchError
from rbench.robust.methods import MethodSpec
from rbench.run import presets
from rbench.run.objective import known_inlier_fit, objective
from rbench.solve import driver
from rbench.solve.interface import SolveResult, Status

#: statuses whose answer the guard may weigh
ANSWER_STATUSES = (Status.CONVERGED, Status.MAX_ITERATIONS)


def branch_method(method: MethodSpec, name: str) -> MethodSpec:
    """The branch method ``name`` (a preset's fallback or second opinion) at its own
    defaults, on the edges ``method`` robustifies (a threshold set on the preset is its
    method's, in that method's units, and does not carry over)."""
    return dataclasses.replace(MethodSpec.parse(name), robustify=method.robustify)


def start_guard(spec, preset, graph, init_fields: dict, file_graph,
                file_start: Callable[[], tuple[Any, dict]]):
    """The preset's start: ``graph`` (started at the preset's init, with its
    ``init_fields``) or, when the file's own initial guess (``file_graph``) has the lower
    objective of ``spec.method``, the file's start and the preset's ``fallback``.  Returns
    ``(graph, init_fields, method, extra)``, ``extra`` the record's account of the choice
    (``start``, ``guard_start``, both objectives, and ``fallback`` when it runs)."""
    robust = objective(graph, spec.method, graph.poses)
    own = objective(file_graph, spec.method, file_graph.poses)
    extra = {"start": spec.options.initial, "guard_start": spec.options.initial,
             "guard_objective_init": robust, "guard_objective_file": own}
    if robust is None or own is None or robust <= own:
        return graph, init_fields, spec.method, extra
    graph, fields = file_start()
    fields["init_time_s"] = init_fields.get("init_time_s")   # spent on the choice
    extra.update(start="file", guard_start="file", fallback=preset.fallback)
    return graph, fields, branch_method(spec.method, preset.fallback), extra


@dataclasses.dataclass
class Branch:
    """One answer the guard weighs: its ``role`` ("preset", "fallback", "second"), the
    ``method`` that gave it, the ``graph`` it was solved on, the ``result`` and the start's
    record fields."""

    role: str
    method: MethodSpec
    graph: Any
    result: SolveResult
    init_fields: dict


def answer_guard(spec, preset, adapter, options, first: Branch,
                 file_start: Callable[[], tuple[Any, dict]], guard: dict,
                 detail=None, say=lambda text: None) -> Branch:
    """The answer kept (:func:`rbench.run.presets.choose`): ``first`` is the branch the
    start guard chose (the preset's, or the fallback's); the fallback from the file's
    guess joins the preset's, and the second opinion joins when the robust start is in
    doubt.  ``guard`` gets ``answer`` and, per branch weighed, its strain, loop closures
    kept and objective (a branch that did not finish: its status); the kept branch's
    result carries the solver time of every solve."""
    if first.result.status not in ANSWER_STATUSES:
        return first
    branches = [first]
    spent = float(first.result.solver_time_s)

    def join(role: str, name: str) -> None:
        nonlocal spent
        left = None if options.timeout_s is None else options.timeout_s - spent
        if left is not None and left <= 0:
            guard[f"answer_{role}_status"] = "no time left"
            return
        say(f"weighing the answer against {name} from the file's start")
        graph, fields = file_start()
        method = branch_method(spec.method, name)
        opts = dataclasses.replace(driver.rebase(adapter, options, spec.method, method),
                                   timeout_s=left)
        t0 = time.perf_counter()
        try:
            result = driver.solve(adapter, graph, method, opts, detail)
        except RbenchError:
            raise
        except Exception as exc:        # a crashed branch is not weighed
            spent += time.perf_counter() - t0
            guard[f"answer_{role}_status"] = f"failed: {type(exc).__name__}: {exc}"
            return
        spent += float(result.solver_time_s)
        if result.status not in ANSWER_STATUSES:
            guard[f"answer_{role}_status"] = result.status.value
            return
        branches.append(Branch(role, method, graph, result, fields))

    weighed: dict[str, presets.Answer] = {}     # each branch measured once

    def pick() -> Branch:
        for b in branches:
            if b.role not in weighed:
                fit = known_inlier_fit(b.graph, spec.method, b.result.poses)
                a = weighed[b.role] = presets.Answer(
                    fit.strain, fit.kept, objective(b.graph, spec.method, b.result.poses),
                    fit.outside)
                guard.update({f"answer_strain_{b.role}": fit.strain,
                              f"answer_kept_{b.role}": fit.kept,
                              f"answer_outside_{b.role}": fit.outside,
                              f"answer_objective_{b.role}": a.objective})
        return branches[presets.choose([weighed[b.role] for b in branches])]

    def in_doubt(kept: Branch) -> bool:
        """The start guard or the answer guard set the robust start aside, or its answer
        pushes known inliers outside the gate where the fallback's does not
        (:func:`rbench.run.presets.doubts`)."""
        if kept.role != "preset":
            return True
        other = weighed.get("fallback")
        return other is not None and presets.doubts(weighed["preset"], other)

    guard["answer_against"] = preset.fallback
    if first.role == "preset":
        join("fallback", preset.fallback)
    kept = pick()
    if preset.second_opinion is not None and in_doubt(kept):
        guard["answer_second"] = preset.second_opinion
        join("second", preset.second_opinion)
        kept = pick()
    guard["answer"] = kept.role
    if kept.role != "preset":
        guard.update(start="file", fallback=preset.second_opinion if kept.role == "second"
                     else preset.fallback)
        kept.init_fields["init_time_s"] = first.init_fields.get("init_time_s")
    kept.result = dataclasses.replace(kept.result, solver_time_s=spent)
    return kept

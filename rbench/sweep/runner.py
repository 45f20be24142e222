"""Running a sweep: which runs to do, claimed in the store, and their records stored.

* **Once per instance.**  Runs are grouped by instance (dataset, outliers, labels,
  reference; :func:`plan`); each instance is built and its reference resolved once
  (:func:`rbench.run.spec.build_instance`, :func:`rbench.run.reference.resolve`, cached on disk)
  and its runs are handed on together, to this machine (:mod:`.local`) or a Dask cluster
  (:mod:`.cluster`).  Either runs each in its own process (:mod:`.isolation`: a hung run is
  stored as ``timeout``, a crashed one as ``failed``).  Finished runs are stored while the
  next ones solve.
* **Resume.**  A run's store key is :func:`rbench.run.record.run_key` (spec, instance content,
  library versions).  Keys already stored are skipped (``rerun="failed"`` redoes runs whose
  status is not converged / max-iterations, ``rerun="all"`` everything).  Each record is
  committed in its own transaction by the parent, so killing a sweep loses at most the runs
  in flight and duplicates nothing.  A run that cannot be stored (a full disk, an
  unwritable artifacts folder) stops the sweep with a one-line :class:`StoreError`; the
  runs in flight are killed and the store keeps whole rows only.
* **Concurrent sweeps.**  Each run is claimed in the store (:meth:`rbench.store.Store.claim`)
  just before it is started: a run another live sweep claimed is left to it, and once this
  sweep's own runs are done it waits for those (polling every :data:`POLL_S`), adds them to
  its membership and counts them as skipped (``Summary.by_other``); a claim whose sweep died
  is taken over and the run done here.  So two sweeps of one config on one store solve
  each run once, and both end with every run.
* **Unsupported rows.**  A method x adapter pair the config records as unsupported is stored
  as an ``unsupported`` row, never run.
"""
from __future__ import annotations

import os
import sqlite3
import time
from typing import Any, Callable

from rbench.run import spec as runs
from rbench.run import reference as reference_mod
from rbench.output import reason as _os_reason
from rbench.run.record import RunRecord, environment, run_key
from rbench.store import StoreError, utc_now
from rbench.sweep.cluster import run_dask
from rbench.sweep.config import SweepSpec
from rbench.sweep.local import run_local
from rbench.sweep.summary import Summary

POLL_S = 1.0
"""How often a sweep looks at the runs another sweep claimed, once its own are done."""


def instance_key(spec: runs.RunSpec) -> tuple:
    """What a run's instance is built from: runs with one key share one instance."""
    return (spec.dataset, None if spec.outliers is None else spec.outliers.to_dict().__repr__(),
            spec.labels, spec.reference, spec.allow_disconnected, spec.read)


def plan(sweep: SweepSpec) -> dict[tuple, list[runs.RunSpec]]:
    """Runs grouped by instance, in the sweep's order."""
    groups: dict[tuple, list[runs.RunSpec]] = {}
    for s in sweep.runs:
        groups.setdefault(instance_key(s), []).append(s)
    return groups


def run_sweep(sweep: SweepSpec, store, jobs: int = 1, timeout_s: float | None = None,
              rerun: str | None = None, scheduler: str | None = None, timing: bool = False,
              progress: Callable[[Summary, str], None] | None = None,
              threads: int | None = None) -> Summary:
    """Run every spec of ``sweep`` not yet in ``store`` (module doc).  ``threads``: BLAS /
    OpenMP threads per local run (default 1, whatever ``jobs``: a run's numbers and times
    then do not depend on how many run beside it; recorded as the record's ``blas_threads``)."""
    if rerun not in (None, "failed", "all"):
        raise ValueError(f"rerun must be None, 'failed' or 'all', got {rerun!r}")
    jobs = 1 if timing else max(1, int(jobs))
    threads = 1 if threads is None else int(threads)
    if threads < 1:
        raise ValueError(f"threads must be >= 1, got {threads}")
    summary = Summary(total=len(sweep.runs) + len(sweep.unsupported))
    t0 = time.perf_counter()
    report = progress or (lambda s, current: None)
    versions = environment()["versions"]
    since = utc_now()                         # runs (re)done after this: by another sweep
    done = store.keys(status=None)
    redo = set()
    if rerun == "failed":
        ok = store.keys(status=["converged", "max-iterations"])
        redo = done - ok
    elif rerun == "all":
        redo = set(done)

    def record(rec: RunRecord, key: str, files: dict) -> None:
        if timing:
            rec = rec.replace(extra={**rec.extra, "load_avg_1m": os.getloadavg()[0]})
        try:
            store.put(rec, key=key, sweep=sweep.name, artifacts=files or None)
        except (OSError, sqlite3.Error) as exc:   # a full disk, an unwritable folder
            raise StoreError(f"{store.path}: cannot store run {key[:12]} ({rec.method} on "
                             f"{rec.adapter}): {_os_reason(exc)}; the sweep stopped, the runs "
                             "stored before it are whole (run it again to resume)") from None
        summary.keys.append(key)
        if rec.status == "unsupported":
            summary.unsupported += 1
        elif rec.ok:
            summary.done += 1
        else:
            summary.failed += 1
            summary.failures.append((rec.status, f"{rec.method} on {rec.adapter}, "
                                                 f"{rec.dataset}: {rec.message}"))
        summary.solver_s += rec.solver_time_s or 0.0
        summary.wall_s = time.perf_counter() - t0
        report(summary, f"{rec.method} on {rec.adapter}, {rec.dataset}: {rec.status}")

    claims = _Claims(store, sweep.name, summary, report,
                     lambda key: since if key in redo else None)
    try:
        pending = _pending(sweep, store, versions, done, redo, summary, record, report, claims)
        while pending is not None:
            if scheduler is not None:
                run_dask(pending, scheduler, timeout_s, record)
            else:
                run_local(pending, jobs, threads, timeout_s, record, report, summary)
            pending = claims.taken_over()
    finally:
        store.release_claims()
    summary.wall_s = time.perf_counter() - t0
    return summary


def _pending(sweep, store, versions, done, redo, summary, record, report, claims):
    """Yield ``(spec, key, instance, reference)`` of each run to do and claimed, building
    each instance once; records unsupported rows; counts skips."""
    unsupported = {s.hash: why for s, why in sweep.unsupported}
    groups = plan(sweep)
    for s, _ in sweep.unsupported:
        groups.setdefault(instance_key(s), []).append(s)
    for specs in groups.values():
        try:
            inst, ref = _instance(specs[0])
        except Exception as exc:  # an instance that cannot be built fails its runs
            for s in specs:
                summary.failed += 1
                summary.failures.append(("failed", f"{s.label} on {s.adapter}, "
                                                   f"{s.dataset}: {type(exc).__name__}: {exc}"))
                report(summary, f"{s.dataset}: {type(exc).__name__}: {exc}")
            continue
        ghash = inst.graph.content_hash()
        for s in specs:
            key = run_key(s.hash, ghash, s.adapter, versions)
            if key in done and key not in redo:
                store.add_to_sweep(key, sweep.name)
                summary.skipped += 1
                report(summary, f"skipped {s.label} on {s.adapter} (done)")
                continue
            if s.hash in unsupported:
                record(runs.stub_record(s, inst, ref, runs.UNSUPPORTED, unsupported[s.hash]),
                       key, {})
                continue
            if claims.take(s, key):
                yield s, key, inst, ref


def _instance(spec: runs.RunSpec):
    """``(instance, reference)`` of a run."""
    inst = runs.build_instance(spec)
    return inst, reference_mod.resolve(spec.reference, inst.graph, inst.clean,
                                       inst.source_dataset)


class _Claims:
    """A sweep's claims (module doc, *Concurrent sweeps*): :meth:`take` claims a run, or
    settles one another sweep did or is doing; :meth:`taken_over` gives the deferred runs
    that became this sweep's."""

    def __init__(self, store, name, summary, report, redo_before):
        self.store, self.name, self.summary, self.report = store, name, summary, report
        self.redo_before = redo_before
        self.deferred: list[tuple[runs.RunSpec, str]] = []

    def take(self, spec, key) -> bool:
        """True: the run is this sweep's to do.  A run stored meanwhile joins the sweep
        as skipped; one a live sweep holds is deferred."""
        try:
            state = self.store.claim(key, self.name, self.redo_before(key))
        except (OSError, sqlite3.Error) as exc:   # a full disk, an unwritable store
            raise StoreError(f"{self.store.path}: cannot claim run {key[:12]} "
                             f"({spec.label} on {spec.adapter}): {_os_reason(exc)}; "
                             "the sweep stopped, the runs stored before it are whole (run "
                             "it again to resume)") from None
        if state == "stored":
            self.store.add_to_sweep(key, self.name)
            self.summary.skipped += 1
            self.summary.by_other += 1
            self.report(self.summary, f"skipped {spec.label} on {spec.adapter} "
                                      "(done by another sweep)")
        elif state == "held":
            self.deferred.append((spec, key))
        return state == "claimed"

    def taken_over(self):
        """The deferred runs that became this sweep's (their claims' sweeps died), polled
        every :data:`POLL_S` until there are some or none is deferred (then None).  This
        sweep holds no claim while it waits, so two waiting sweeps never wait for each
        other."""
        while self.deferred:
            waiting, self.deferred = self.deferred, []
            mine = [(s, k) for s, k in waiting if self.take(s, k)]
            if mine:
                return self._built(mine)
            if self.deferred:
                self.report(self.summary, f"waiting for {len(self.deferred)} runs another "
                                          "sweep is doing")
                time.sleep(POLL_S)
        return None

    def _built(self, runs):
        """``(spec, key, instance, reference)`` of each run, an instance built once per
        group (a failure fails its runs, as in :func:`_pending`)."""
        built: dict[tuple, Any] = {}
        for s, key in runs:
            if instance_key(s) not in built:
                try:
                    built = {instance_key(s): _instance(s)}
                except Exception as exc:  # noqa: BLE001 -- counted as a failed run
                    built = {instance_key(s): f"{s.dataset}: {type(exc).__name__}: {exc}"}
            if isinstance(built[instance_key(s)], str):
                self.summary.failed += 1
                self.report(self.summary, built[instance_key(s)])
                continue
            yield (s, key, *built[instance_key(s)])


def describe(sweep: SweepSpec, store) -> str:
    """What ``--dry-run`` prints: the expanded runs per axis, how many are stored already,
    and an estimate of the rest from the store's past runs of the same dataset, method and
    adapter (median wall time), where it has any."""
    import collections
    import statistics

    versions = environment()["versions"]
    done = store.keys(status=None)
    past: dict[tuple, list[float]] = collections.defaultdict(list)
    for r in store.records():
        if r.total_time_s is not None:
            past[(r.dataset, r.method, r.adapter)].append(r.total_time_s)
    lines = [f"sweep {sweep.name} ({sweep.path}): {len(sweep.runs)} runs"
             + (f" + {len(sweep.unsupported)} unsupported rows" if sweep.unsupported else "")]
    for axis, get in (("datasets", lambda s: s.dataset), ("methods", lambda s: s.label),
                      ("adapters", lambda s: s.adapter)):
        c = collections.Counter(get(s) for s in sweep.runs)
        lines.append(f"  {axis}: " + ", ".join(f"{k} ({v})" for k, v in c.items()))
    todo, estimate, unknown = 0, 0.0, 0
    for specs in plan(sweep).values():
        ghash = runs.build_instance(specs[0]).graph.content_hash()
        for s in specs:
            if run_key(s.hash, ghash, s.adapter, versions) in done:
                continue
            todo += 1
            t = past.get((s.dataset, s.label, s.adapter))
            if t:
                estimate += statistics.median(t)
            else:
                unknown += 1
    lines.append(f"  stored already: {len(sweep.runs) - todo}; to run: {todo}")
    if todo and unknown == todo:
        lines.append(f"  estimate: none yet (no run of these {todo} has a stored history; "
                     "a run's time is known once it has run in this store)")
    elif todo:
        known = todo - unknown
        lines.append(f"  estimate: {estimate:.0f} s of run time for the {known} runs with a "
                     f"stored history" + (f"; {unknown} runs have none" if unknown else ""))
    return "\n".join(lines)

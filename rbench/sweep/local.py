"""Running a sweep's runs on this machine: at most ``jobs`` isolated runs at a time
(:mod:`.isolation`), each forked by its instance's holder; the next run's instance is built,
and finished runs are stored, while the others solve.  Each initial guess (``init``) of an
instance is computed once, by the sweep's process (:class:`_Inits`), and sent with its runs.
The alternative to :mod:`.cluster` (Dask); :func:`rbench.sweep.runner.run_sweep` picks one."""
from __future__ import annotations

from typing import Any

from rbench.run import spec as runs
from rbench.solve.interface import Status, get_adapter
from rbench.sweep.isolation import Holder, Run, hard_timeout, stub, wait_any


class _Inits:
    """The initial guesses of the instance being run, each computed once in the sweep's
    process (not per run, and not in a holder, whose forks must start with BLAS untouched)
    and sent with each run: a robust initialization costs seconds, a run on the same
    instance and start as many times as there are methods and adapters."""

    def __init__(self):
        self.inst, self.by_label = None, {}

    def get(self, inst, label: str):
        """The :class:`~rbench.init.strategies.InitResult` of ``label`` on ``inst`` (None for
        ``file``: the run's own poses), or the failure's message."""
        if label == "file":
            return None
        if inst is not self.inst:               # instances come grouped: keep one's guesses
            self.inst, self.by_label = inst, {}
        if label not in self.by_label:
            try:
                self.by_label[label] = runs.initial_guess_for(inst, label)
            except Exception as exc:  # noqa: BLE001 -- the runs from it are failed runs
                self.by_label[label] = f"initial guess {label}: {type(exc).__name__}: {exc}"
        return self.by_label[label]


def run_local(pending, jobs, threads, timeout_s, record, report, summary) -> None:
    """At most ``jobs`` runs at a time, each forked by its instance's holder; the next
    run's instance is built, and finished runs are stored, while the others solve.
    ``pending`` yields ``(spec, key, instance, reference)``; ``record(record, key,
    artifacts)`` stores a finished run, ``report(summary, current)`` tells the progress."""
    running: list[Run] = []
    holders: dict[int, Holder] = {}           # id(instance) -> its holder
    adapters: dict[str, Any] = {}
    inits = _Inits()
    it = iter(pending)
    ahead: list = []

    def fetch() -> bool:
        if not ahead:
            try:
                ahead.append(next(it))
            except StopIteration:
                return False
        return True

    def retire(keep=None) -> None:            # instances come grouped: close the others
        for k in [k for k, h in holders.items() if k != keep and not h.runs]:
            holders.pop(k).close()

    def launch() -> None:
        while len(running) < jobs and fetch():
            spec, key, inst, ref = ahead.pop()
            init = inits.get(inst, spec.options.initial)
            if isinstance(init, str):              # the initial guess failed: so did the run
                record(stub(spec, inst, ref, Status.FAILED.value, init, 0.0), key, {})
                continue
            h = holders.get(id(inst))
            if h is None or h.dead:                # a new instance, or its holder died
                retire()
                holders[id(inst)] = Holder(inst, ref)
            if spec.adapter not in adapters:
                adapters[spec.adapter] = get_adapter(spec.adapter)
            running.append(holders[id(inst)].start(
                spec, key, adapters[spec.adapter], hard_timeout(spec, timeout_s), threads,
                init))
            report(summary, f"started {spec.label} on {spec.adapter}, {spec.dataset}")

    try:
        while True:
            launch()
            if not running:
                break
            fetch()
            deadlines = [r.deadline for r in running if r.deadline is not None]
            wait_any(running, min(deadlines) if deadlines else None)
            finished = [(r, out) for r in running if (out := r.poll()) is not None]
            for r, _ in finished:
                running.remove(r)
            launch()                   # the next runs solve while these are stored
            for r, (rec, result) in finished:
                record(rec, r.key, r.files(rec, result))
            retire(keep=id(ahead[0][2]) if ahead else None)
    finally:
        for r in running:
            r.kill()
        for h in holders.values():
            h.close()

"""Running a sweep: every run isolated in its own process, results in the store.

* **Once per instance.**  Runs are grouped by instance (dataset, outliers, labels,
  reference); each instance is built and its reference resolved once
  (:func:`rbench.run.spec.build_instance`, :func:`rbench.run.reference.resolve`, cached on disk),
  then sent once to a holder process (:class:`_Holder`), which forks one child per method
  and adapter on it, so nothing is loaded, corrupted or pickled again per run.  Each
  initial guess (``init``) of an instance is computed once too, by the sweep's process
  (:class:`_Inits`), and sent with its runs.  Finished runs are stored while the next ones
  solve.
* **Isolation.**  A child runs :func:`rbench.run.spec.execute` in its own process group and dies
  with its holder, which dies with the sweep (``PR_SET_PDEATHSIG``); one that outlives its
  hard timeout is killed with its whole group and stored as ``timeout`` (the Ceres helper,
  in a group of its own, dies with its run: ``adapters/ceres_backend/lifetime.py``); one
  that dies (a segfault in C++, ``os._exit``) is stored as ``failed`` with its signal or
  exit code.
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
* **Dask.**  With ``scheduler=ADDRESS`` the runs are tasks on a ``distributed`` cluster;
  each worker builds (and keeps) the instances and initial guesses it needs and forks the
  same isolated child;
  the records come back to this process, which writes the store.
"""
from __future__ import annotations

import ctypes
import dataclasses
import functools
import multiprocessing as mp
import os
import pickle
import signal
import sqlite3
import sys
import tempfile
import time
import traceback
from typing import Any, Callable

from rbench.run import spec as runs
from rbench.run import reference as reference_mod
from rbench.solve.interface import SolveOptions, Status, get_adapter
from rbench.errors import ConfigError
from rbench.robust.methods import MethodSpec
from rbench.output import reason as _os_reason
from rbench.run.record import RunRecord, environment, run_key, use_environment
from rbench.store import StoreError, utc_now
from rbench.sweep.config import SweepSpec

GRACE_S = 30.0
"""Hard limit of a run beyond its solver timeout (instance set-up, metrics, slack)."""
POLL_S = 1.0
"""How often a sweep looks at the runs another sweep claimed, once its own are done."""
DASK_CONNECT_S = 5.0
"""How long a sweep tries to reach its Dask scheduler before giving up."""


@dataclasses.dataclass
class Summary:
    total: int = 0
    skipped: int = 0
    done: int = 0
    failed: int = 0
    unsupported: int = 0
    by_other: int = 0           # of the skipped: runs a concurrent sweep did meanwhile
    wall_s: float = 0.0
    solver_s: float = 0.0
    keys: list = dataclasses.field(default_factory=list, repr=False)
    failures: list = dataclasses.field(default_factory=list, repr=False)
    """``(status, "method on adapter, dataset: message")`` of each failed run, in order."""

    @property
    def remaining(self) -> int:
        return self.total - self.skipped - self.done - self.failed - self.unsupported


def instance_key(spec: runs.RunSpec) -> tuple:
    return (spec.dataset, None if spec.outliers is None else spec.outliers.to_dict().__repr__(),
            spec.labels, spec.reference, spec.allow_disconnected)


def plan(sweep: SweepSpec) -> dict[tuple, list[runs.RunSpec]]:
    """Runs grouped by instance, in the sweep's order."""
    groups: dict[tuple, list[runs.RunSpec]] = {}
    for s in sweep.runs:
        groups.setdefault(instance_key(s), []).append(s)
    return groups


def hard_timeout(spec: runs.RunSpec, timeout_s: float | None) -> float | None:
    """The wall-time limit after which a run's process is killed."""
    if timeout_s is not None:
        return timeout_s
    t = spec.options.timeout_s
    return None if t is None else 2.0 * t + GRACE_S


# ------------------------------------------------------------------------------ one run
PRELOAD = "rbench.sweep.preload"
_CONTEXT = None


def _context():
    """The multiprocessing context runs start from: a fork server, i.e. a fresh process
    (exec'd, never a copy of this one) that has imported numpy, SciPy, CHOLMOD, GTSAM and
    g2o but never run them.  Children forked from a process that has used OpenMP or a
    threaded BLAS hang in their first parallel region (CHOLMOD's supernodal factorization
    does, measured); children of the fork server start clean and cost a fork, not an
    interpreter start."""
    global _CONTEXT
    if _CONTEXT is None:
        ctx = mp.get_context("forkserver")
        ctx.set_forkserver_preload([PRELOAD])
        _CONTEXT = ctx
    return _CONTEXT


def _die_with_parent() -> None:
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL)                 # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _child(out_path: str, spec: runs.RunSpec, adapter, inst, ref, threads: int,
           pools, init=None) -> None:
    """Body of a run (a fork of its instance's holder): execute from the initial guess
    ``init`` (computed by the sweep; None: the file's poses), pickle ``(record dict,
    solve result)`` to ``out_path`` (written whole, then renamed).  Never returns."""
    code = 0
    try:
        _die_with_parent()
        os.setpgid(0, 0)
        limits = pools.limit(limits=threads)          # BLAS / OpenMP threads of this run
        try:
            out = runs.execute(spec, adapter, inst, ref, init=init)
            rec = out.record.replace(blas_threads=threads)
            res = out.result                          # arrays; the record kept its extras
            msg = (rec.to_dict(), None if res is None else dataclasses.replace(res, extra={}))
        except BaseException as exc:  # noqa: BLE001 -- reported as a failed run
            msg = ("error", f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=5)}")
        del limits
        with open(out_path + ".part", "wb") as fh:
            pickle.dump(msg, fh, protocol=pickle.HIGHEST_PROTOCOL)
        os.replace(out_path + ".part", out_path)
    except BaseException:  # noqa: BLE001 -- the parent records a failed run; say why
        traceback.print_exc()
        code = 70
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)


def _hold(conn, inst, ref, env: dict, renv: dict) -> None:
    """Body of an instance's holder: wait for ``("run", spec, adapter, out_path,
    threads, init)`` and fork :func:`_child` for each (replying ``("started", pid)``); report
    each child's end as ``("exit", pid, exit code)`` (negative: killed by that signal);
    end on ``("stop",)`` or when the sweep's end of the pipe closes.  The holder itself
    never solves anything, so its forks start clean (see :func:`_context`)."""
    import gc
    from multiprocessing.connection import wait

    from threadpoolctl import ThreadpoolController

    _die_with_parent()
    os.environ.clear()
    os.environ.update(env)                            # the sweep's, not the fork server's
    use_environment(renv)                             # versions, commit, host: the sweep's
    pools = ThreadpoolController()                    # finds the BLAS / OpenMP libraries once
    gc.freeze()       # a child's collections skip what it inherits: no copy-on-write of it
    children: dict[Any, int] = {}                     # pidfd (or pid) -> pid
    pidfd = getattr(os, "pidfd_open", None)
    while True:
        ready = wait([conn, *(fd for fd in children if pidfd)], None if pidfd else 0.01)
        for r in ready:
            if r is not conn:
                pid = children.pop(r)
                os.close(r)
                conn.send(("exit", pid, os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1])))
                continue
            try:
                msg = conn.recv()
            except EOFError:
                os._exit(0)
            if msg[0] == "stop":
                os._exit(0)
            _, spec, adapter, out_path, threads, init = msg
            pid = os.fork()
            if pid == 0:
                conn.close()
                _child(out_path, spec, adapter, inst, ref, threads, pools, init)
            try:
                os.setpgid(pid, pid)
            except OSError:
                pass
            children[pidfd(pid) if pidfd else pid] = pid
            conn.send(("started", pid))
        if not pidfd:                                  # no pidfd: poll the children
            for key, pid in list(children.items()):
                done, status = os.waitpid(pid, os.WNOHANG)
                if done:
                    del children[key]
                    conn.send(("exit", pid, os.waitstatus_to_exitcode(status)))


class _Holder:
    """One process per instance (started by :func:`_context`, the instance sent once)
    that forks a child per run: a run costs a fork, not a process start and a copy of its
    instance.  Every run is still its own process, in its own process group."""

    def __init__(self, inst, ref):
        self.inst, self.ref = inst, ref
        ctx = _context()
        self.conn, theirs = ctx.Pipe()
        self.proc = ctx.Process(target=_hold, args=(theirs, inst, ref, dict(os.environ),
                                                    environment()))
        cfg = mp.current_process()._config        # Dask workers are daemonic processes;
        daemonic = cfg.pop("daemon", None)        # our holders are waited for, never orphaned
        try:
            self.proc.start()
        finally:
            if daemonic is not None:
                cfg["daemon"] = daemonic
        theirs.close()
        self.runs: dict[int, _Run] = {}
        self.dead = False                         # its pipe closed: it and its runs are gone

    def start(self, spec, key, adapter, limit, threads: int, init=None) -> "_Run":
        fd, out_path = tempfile.mkstemp(prefix="rbench-run-", suffix=".pkl")
        os.close(fd)
        os.unlink(out_path)
        t0 = time.perf_counter()
        try:
            self.conn.send(("run", spec, adapter, out_path, threads, init))
            while (reply := self.conn.recv())[0] == "exit":     # another run's end
                self._exited(reply)
        except (EOFError, OSError) as exc:
            self.dead = True
            reply = ("lost", f"{type(exc).__name__}: {exc}")
        run = _Run(self, spec, key, out_path, limit, t0, reply)
        if run.pid is not None:
            self.runs[run.pid] = run
        return run

    def collect(self) -> None:
        """Read the exits the holder has reported."""
        try:
            while self.conn.poll():
                self._exited(self.conn.recv())
        except (EOFError, OSError):               # the holder died: so did its runs
            self.dead = True
            for run in self.runs.values():
                run.code = -signal.SIGKILL
            self.runs.clear()

    def _exited(self, msg) -> None:
        _, pid, code = msg
        self.runs.pop(pid).code = code

    def close(self) -> None:
        for run in list(self.runs.values()):
            run.kill()
        try:
            self.conn.send(("stop",))
        except OSError:
            pass
        self.proc.join(10)
        if self.proc.exitcode is None:
            self.proc.kill()
            self.proc.join()
        self.conn.close()


class _Run:
    """One run, forked by its instance's :class:`_Holder`."""

    def __init__(self, holder, spec, key, out_path, limit, t0, reply):
        self.holder, self.spec, self.key, self.out_path = holder, spec, key, out_path
        self.limit, self.t0 = limit, t0
        self.pid = reply[1] if reply[0] == "started" else None
        self.code = None if self.pid is not None else 70
        self.lost = None if self.pid is not None else f"its holder process is gone ({reply[1]})"

    @property
    def deadline(self) -> float | None:
        return None if self.limit is None else self.t0 + self.limit

    def files(self, rec: RunRecord, result) -> dict[str, str]:
        """The run's artifacts (:func:`rbench.run.spec.artifacts`, the sweep's short set)."""
        if result is None:
            return {}
        outcome = runs.RunOutcome(rec, self.holder.inst.graph, result, self.holder.ref.poses)
        return runs.artifacts(outcome, full=False)

    def poll(self):
        """None while running, else ``(record, solve result or None)``; the artifacts are
        made from both by :meth:`files` (in the sweep's process, while the next run
        solves)."""
        inst, ref = self.holder.inst, self.holder.ref
        if self.code is None:
            self.holder.collect()
        if self.code is None:
            if self.deadline is not None and time.perf_counter() > self.deadline:
                self.kill()
                return _stub(self.spec, inst, ref, Status.TIMEOUT.value,
                             f"killed after {self.limit:g} s (hard limit of the sweep)",
                             time.perf_counter() - self.t0), None
            return None
        wall = time.perf_counter() - self.t0
        self._reap_group()
        try:
            with open(self.out_path, "rb") as fh:
                msg = pickle.load(fh)
            os.unlink(self.out_path)
        except (OSError, EOFError, pickle.UnpicklingError):
            msg = None
        if msg is None:
            code = self.code
            why = self.lost or (f"killed by signal {-code}" if code < 0
                                else f"exited with status {code}")
            return _stub(self.spec, inst, ref, Status.FAILED.value,
                         f"the run's process died ({why}) without a result", wall), None
        if msg[0] == "error":
            return _stub(self.spec, inst, ref, Status.FAILED.value, msg[1], wall), None
        return RunRecord.from_dict(msg[0]), msg[1]

    def _reap_group(self):
        if self.pid is None:
            return
        try:                                  # helper processes the run left behind
            os.killpg(self.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass

    def kill(self):
        """Kill the run's process group and wait for its holder to report its end."""
        self._reap_group()
        deadline = time.perf_counter() + 10
        while self.code is None and not self.holder.dead and time.perf_counter() < deadline:
            try:
                self.holder.conn.poll(0.05)
            except OSError:
                break
            self.holder.collect()
        if self.code is None:
            self.code = -signal.SIGKILL
            self.holder.runs.pop(self.pid, None)
        for p in (self.out_path, self.out_path + ".part"):
            if os.path.exists(p):
                os.unlink(p)


def _stub(spec, inst, ref, status, message, wall_s) -> RunRecord:
    rec = runs.stub_record(spec, inst, ref, status, message)
    return rec.replace(total_time_s=wall_s)


def run_isolated(spec: runs.RunSpec, inst, ref, limit: float | None, init=None):
    """One run in its own process (one BLAS thread: a Dask worker is one slot), waited
    for: ``(record, artifacts)``."""
    holder = _Holder(inst, ref)
    try:
        run = holder.start(spec, None, get_adapter(spec.adapter), limit, 1, init)
        while (out := run.poll()) is None:
            _wait([run], run.deadline)
        return out[0], run.files(*out)
    finally:
        holder.close()


def _wait(runs, deadline: float | None) -> None:
    """Block until a holder of ``runs`` reports, or ``deadline`` (perf_counter) passes;
    not at all if one of them has ended already."""
    from multiprocessing.connection import wait

    if any(r.code is not None for r in runs):
        return
    timeout = None if deadline is None else max(0.0, deadline - time.perf_counter())
    wait(list({id(r.holder): r.holder.conn for r in runs}.values()), timeout)


# ------------------------------------------------------------------------------ a sweep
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
                _run_dask(pending, scheduler, timeout_s, record)
            else:
                _run_local(pending, jobs, threads, timeout_s, record, report, summary)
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
                summary.failures.append(("failed", f"{s.method.label} on {s.adapter}, "
                                                   f"{s.dataset}: {type(exc).__name__}: {exc}"))
                report(summary, f"{s.dataset}: {type(exc).__name__}: {exc}")
            continue
        ghash = inst.graph.content_hash()
        for s in specs:
            key = run_key(s.hash, ghash, s.adapter, versions)
            if key in done and key not in redo:
                store.add_to_sweep(key, sweep.name)
                summary.skipped += 1
                report(summary, f"skipped {s.method.label} on {s.adapter} (done)")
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
                             f"({spec.method.label} on {spec.adapter}): {_os_reason(exc)}; "
                             "the sweep stopped, the runs stored before it are whole (run "
                             "it again to resume)") from None
        if state == "stored":
            self.store.add_to_sweep(key, self.name)
            self.summary.skipped += 1
            self.summary.by_other += 1
            self.report(self.summary, f"skipped {spec.method.label} on {spec.adapter} "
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


def _run_local(pending, jobs, threads, timeout_s, record, report, summary) -> None:
    """At most ``jobs`` runs at a time, each forked by its instance's holder; the next
    run's instance is built, and finished runs are stored, while the others solve."""
    running: list[_Run] = []
    holders: dict[int, _Holder] = {}          # id(instance) -> its holder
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
                record(_stub(spec, inst, ref, Status.FAILED.value, init, 0.0), key, {})
                continue
            h = holders.get(id(inst))
            if h is None or h.dead:                # a new instance, or its holder died
                retire()
                holders[id(inst)] = _Holder(inst, ref)
            if spec.adapter not in adapters:
                adapters[spec.adapter] = get_adapter(spec.adapter)
            running.append(holders[id(inst)].start(
                spec, key, adapters[spec.adapter], hard_timeout(spec, timeout_s), threads,
                init))
            report(summary, f"started {spec.method.label} on {spec.adapter}, {spec.dataset}")

    try:
        while True:
            launch()
            if not running:
                break
            fetch()
            deadlines = [r.deadline for r in running if r.deadline is not None]
            _wait(running, min(deadlines) if deadlines else None)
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


# ------------------------------------------------------------------------------ Dask
@functools.lru_cache(maxsize=8)
def _worker_instance(spec_json: str):
    import json

    spec = runs.RunSpec.from_dict(json.loads(spec_json))
    inst = runs.build_instance(spec)
    ref = reference_mod.resolve(spec.reference, inst.graph, inst.clean, inst.source_dataset)
    return inst, ref


@functools.lru_cache(maxsize=8)
def _worker_init(spec_json: str, label: str):
    if label == "file":
        return None
    return runs.initial_guess_for(_worker_instance(spec_json)[0], label)


def dask_task(spec_dict: dict[str, Any], limit: float | None):
    """What a Dask worker runs: the instance and initial guess (cached per worker), one
    isolated run."""
    import json

    spec = runs.RunSpec.from_dict(spec_dict)
    inst_spec = dataclasses.replace(spec, method=MethodSpec(), adapter="numpy",
                                    options=SolveOptions())
    key = json.dumps(inst_spec.to_dict(), sort_keys=True)
    inst, ref = _worker_instance(key)
    rec, files = run_isolated(spec, inst, ref, limit, _worker_init(key, spec.options.initial))
    return rec.to_dict(), files


def _run_dask(pending, scheduler, timeout_s, record) -> None:
    from distributed import Client, as_completed

    try:
        client = Client(scheduler, timeout=DASK_CONNECT_S)
    except (OSError, ValueError, TimeoutError) as exc:
        raise ConfigError(f"Dask scheduler {scheduler}: cannot connect within "
                          f"{DASK_CONNECT_S:g} s ({exc})") from None
    with client:
        futures = {}
        for spec, key, inst, ref in pending:
            f = client.submit(dask_task, spec.to_dict(), hard_timeout(spec, timeout_s),
                              pure=False, key=f"rbench-{key[:16]}-{time.time_ns()}")
            futures[f] = (spec, key, inst, ref)
        for f in as_completed(futures):
            spec, key, inst, ref = futures.pop(f)
            try:
                rec_dict, files = f.result()
                rec = RunRecord.from_dict(rec_dict)
            except Exception as exc:  # a lost worker or a task error is a failed run
                rec, files = _stub(spec, inst, ref, Status.FAILED.value,
                                   f"Dask: {type(exc).__name__}: {exc}", 0.0), {}
            record(rec, key, files)


def plain_progress(stream=sys.stderr, every_s: float = 10.0):
    """Periodic one-line progress for a stream that is not a terminal."""
    last = [0.0]

    def report(s: Summary, current: str) -> None:
        now = time.monotonic()
        if now - last[0] >= every_s or s.remaining == 0:
            last[0] = now
            print(f"sweep: {s.done} done, {s.failed} failed, {s.skipped} skipped, "
                  f"{s.remaining} remaining ({s.wall_s:.0f} s) | {current}", file=stream,
                  flush=True)
    return report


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
    for axis, get in (("datasets", lambda s: s.dataset), ("methods", lambda s: s.method.label),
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
            t = past.get((s.dataset, s.method.label, s.adapter))
            if t:
                estimate += statistics.median(t)
            else:
                unknown += 1
    lines.append(f"  stored already: {len(sweep.runs) - todo}; to run: {todo}")
    if todo:
        known = todo - unknown
        lines.append(f"  estimate: {estimate:.0f} s of run time for the {known} runs with a "
                     f"stored history" + (f"; {unknown} runs have none" if unknown else ""))
    return "\n".join(lines)

"""One run of a sweep in its own process, with a hard wall-time limit, and whatever becomes
of that process turned into a record.

* **Holders.**  A holder process per instance (:class:`Holder`, started from a fork server,
  :func:`_context`, the instance and reference sent to it once) forks one child per run on
  it, so nothing is loaded, corrupted or pickled again per run: a run costs a fork, not a
  process start and a copy of its instance.
* **Isolation.**  A child runs :func:`rbench.run.spec.execute` in its own process group and dies
  with its holder, which dies with the sweep (``PR_SET_PDEATHSIG``); one that outlives its
  hard timeout (:func:`hard_timeout`) is killed with its whole group and recorded as
  ``timeout`` (the Ceres helper, in a group of its own, dies with its run:
  ``adapters/ceres_backend/lifetime.py``); one that dies (a segfault in C++, ``os._exit``)
  is recorded as ``failed`` with its signal or exit code (:meth:`Run.poll`).

Its own module so that the local scheduler (:mod:`.local`) and a Dask worker
(:mod:`.cluster`) run one and the same isolated child.
"""
from __future__ import annotations

import ctypes
import dataclasses
import multiprocessing as mp
import os
import pickle
import signal
import sys
import tempfile
import time
import traceback
from typing import Any

from rbench.run import spec as runs
from rbench.solve.interface import Status, get_adapter
from rbench.run.record import RunRecord, environment, use_environment

GRACE_S = 30.0
"""Hard limit of a run beyond its solver timeout (instance set-up, metrics, slack)."""


def hard_timeout(spec: runs.RunSpec, timeout_s: float | None) -> float | None:
    """The wall-time limit after which a run's process is killed."""
    if timeout_s is not None:
        return timeout_s
    t = spec.options.timeout_s
    return None if t is None else 2.0 * t + GRACE_S


PRELOAD = "rbench.sweep.preload"
"""The module the fork server imports before it forks anything (:func:`_context`)."""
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


class Holder:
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
        self.runs: dict[int, Run] = {}
        self.dead = False                         # its pipe closed: it and its runs are gone

    def start(self, spec, key, adapter, limit, threads: int, init=None) -> "Run":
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
        run = Run(self, spec, key, out_path, limit, t0, reply)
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


class Run:
    """One run, forked by its instance's :class:`Holder`."""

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
                return stub(self.spec, inst, ref, Status.TIMEOUT.value,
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
            return stub(self.spec, inst, ref, Status.FAILED.value,
                         f"the run's process died ({why}) without a result", wall), None
        if msg[0] == "error":
            return stub(self.spec, inst, ref, Status.FAILED.value, msg[1], wall), None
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


def stub(spec, inst, ref, status, message, wall_s) -> RunRecord:
    """The record of a run that produced none of its own (killed, died, its initial guess
    or its Dask task failed): ``status`` and ``message``, and the wall time it took."""
    rec = runs.stub_record(spec, inst, ref, status, message)
    return rec.replace(total_time_s=wall_s)


def run_isolated(spec: runs.RunSpec, inst, ref, limit: float | None, init=None):
    """One run in its own process (one BLAS thread: a Dask worker is one slot), waited
    for: ``(record, artifacts)``."""
    holder = Holder(inst, ref)
    try:
        run = holder.start(spec, None, get_adapter(spec.adapter), limit, 1, init)
        while (out := run.poll()) is None:
            wait_any([run], run.deadline)
        return out[0], run.files(*out)
    finally:
        holder.close()


def wait_any(runs, deadline: float | None) -> None:
    """Block until a holder of ``runs`` reports, or ``deadline`` (perf_counter) passes;
    not at all if one of them has ended already."""
    from multiprocessing.connection import wait

    if any(r.code is not None for r in runs):
        return
    timeout = None if deadline is None else max(0.0, deadline - time.perf_counter())
    wait(list({id(r.holder): r.holder.conn for r in runs}.values()), timeout)

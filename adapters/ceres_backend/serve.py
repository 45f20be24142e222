"""The client side of ``rbench_ceres --serve``: one helper process that keeps a pose graph
loaded as a Ceres problem and runs weighted least-squares solves on request.

Why: rbench's outer loops (:func:`rbench.robust.gnc.run`, :func:`rbench.robust.adaptive.run`) are written
once, in Python, and drive every back-end through ``solve(x_from, weights, cap)``.  For
Ceres that solve has to cross a process boundary; keeping the process and its
``ceres::Problem`` alive across the calls leaves only the poses and weights to send.

The framing (little-endian, fixed layout; the helper's header comment "Serve mode" is the
other half): the helper announces ``"RBCS"``, version, n, p, m and the vertex ids; a
request is ``kind cap budget`` then n·p poses and m weights; a reply is ``"RBCR"``, status,
iterations, accepted steps, solver seconds, cost, message length, then the poses, the
per-edge ``x²`` and the message.  Every read waits at most until a deadline: a helper
that overruns it is killed with its whole process group (:class:`Overrun`); one that dies
or answers garbage raises :class:`rbench.errors.RbenchError` carrying its stderr.  The
group dies with this process too, however it ends (:mod:`.lifetime`).
"""
from __future__ import annotations

import dataclasses
import json
import os
import select
import struct
import subprocess
import time
from pathlib import Path

import numpy as np

from rbench.solve.interface import Status
from rbench.errors import RbenchError

from . import lifetime

VERSION = 2
QUIT, SOLVE, EVALUATE, OPTIONS = 0, 1, 2, 3
STATUSES = (Status.CONVERGED, Status.MAX_ITERATIONS, Status.TIMEOUT, Status.FAILED)
_READY = struct.Struct("<4sIIII")
_REQUEST = struct.Struct("<Iid")
_REPLY = struct.Struct("<4sIiiddI")


class Overrun(Exception):
    """The helper did not answer before the deadline; it has been killed."""


@dataclasses.dataclass
class Reply:
    """One answered request: poses ``(n, p)`` in the caller's vertex order, ``x2`` ``(m,)``
    (unweighted, at those poses), Ceres' final ``cost`` (½ Σ w x²), all Ceres steps
    (``iterations``, rejected included) and the helper's time in ``ceres::Solve``."""

    status: Status
    iterations: int
    successful_steps: int
    solver_s: float
    cost: float
    poses: np.ndarray
    x2: np.ndarray
    message: str


def failure(returncode: int, stderr: str) -> RbenchError:
    """The error of a helper that ended with ``returncode``: its stderr, or a note that
    there was none."""
    how = f"was killed by signal {-returncode}" if returncode < 0 \
        else f"exited with status {returncode}"
    return RbenchError(f"rbench_ceres {how}: {stderr.strip() or '(no message on stderr)'}")


def handle(f) -> tuple[str, list[int]]:
    """The helper's name for ``f`` -- a path, or an open file (an unnamed one:
    :func:`.lifetime.path`) -- and the descriptors it must inherit for it."""
    if hasattr(f, "fileno"):
        return lifetime.path(f), [f.fileno()]
    return str(f), []


class Server:
    """``rbench_ceres --serve GRAPH SPEC`` for the poses of ``ids`` (rbench's vertex order);
    ``graph`` and ``spec``: paths or open files (:func:`handle`).

    ``deadline`` (``time.perf_counter()`` seconds, None: none) bounds every wait, the
    start-up included; the caller passes each solve the time left itself.  The helper runs
    in a :class:`~.lifetime.Group` (it dies with this process) and writes its stderr to an
    unnamed file (a full stderr pipe could block it)."""

    def __init__(self, exe: Path, graph, spec, ids: np.ndarray, n_edges: int,
                 pose_size: int, deadline: float | None):
        self.deadline = deadline
        self.solves = self.requests = 0
        self.round_trip_s = 0.0    # Σ over requests of (time to the reply − helper's solve)
        (gname, gfds), (sname, sfds) = handle(graph), handle(spec)
        self._group, self._err = lifetime.Group(), lifetime.unnamed()
        try:
            self._proc = self._group.popen([str(exe), "--serve", gname, sname],
                                           stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                           stderr=self._err, pass_fds=gfds + sfds)
        except BaseException:
            self._group.close()
            self._err.close()
            raise
        os.set_blocking(self._proc.stdin.fileno(), False)
        try:
            magic, version, n, p, m = _READY.unpack(self._read(_READY.size))
            if magic != b"RBCS" or version != VERSION:
                raise self._garbage(f"start-up announcement {magic!r} version {version}")
            if (n, p, m) != (len(ids), pose_size, n_edges):
                raise self._garbage(f"graph: {n} poses of {p} and {m} edges, expected "
                                    f"{len(ids)} of {pose_size} and {n_edges}")
            theirs = np.frombuffer(self._read(8 * n), "<i8")
        except BaseException:
            self.close(kill=True)
            raise
        self.n, self.p, self.m = n, p, m
        order = {int(v): k for k, v in enumerate(theirs)}
        self._to_helper = np.array([order[int(v)] for v in ids]) \
            if not np.array_equal(theirs, ids) else None   # helper row of each of our poses

    # -------------------------------------------------------------------- requests
    def request(self, kind: int, poses: np.ndarray, weights: np.ndarray | None = None,
                cap: int | None = None, budget_s: float | None = None) -> Reply:
        """One solve (``weights``, accepted-step ``cap`` or None: to convergence, Ceres
        time limit ``budget_s`` or None) or evaluation (``x²`` at ``poses``)."""
        t0 = time.perf_counter()
        x = np.ascontiguousarray(poses, "<f8")
        if self._to_helper is not None:
            x = x[np.argsort(self._to_helper)]
        w = np.ones(self.m) if weights is None else weights
        head = _REQUEST.pack(kind, -1 if cap is None else int(cap),
                             -1.0 if budget_s is None else float(budget_s))
        self._write(head + x.tobytes() + np.ascontiguousarray(w, "<f8").tobytes())
        magic, status, its, ok, solver_s, cost, nmsg = _REPLY.unpack(self._read(_REPLY.size))
        if magic != b"RBCR" or status >= len(STATUSES):
            raise self._garbage(f"reply {magic!r} with status {status}")
        body = self._read(8 * (self.n * self.p + self.m) + nmsg)
        k = 8 * self.n * self.p
        out = np.frombuffer(body[:k], "<f8").reshape(self.n, self.p)
        if self._to_helper is not None:
            out = out[self._to_helper]
        x2 = np.frombuffer(body[k:k + 8 * self.m], "<f8")
        self.solves += kind == SOLVE
        self.requests += 1
        self.round_trip_s += time.perf_counter() - t0 - solver_s
        return Reply(STATUSES[status], its, ok, solver_s, cost, out.copy(), x2.copy(),
                     body[k + 8 * self.m:].decode("utf-8", "replace"))

    def options(self, poses: np.ndarray) -> dict:
        """The ``ceres::Solver::Options`` every solve is given (cap and time limit aside),
        as the helper reads them back (its ``solver_options``)."""
        text = self.request(OPTIONS, poses).message
        try:
            return json.loads(text)
        except ValueError:
            raise self._garbage(f"solver options {text[:80]!r}") from None

    def close(self, kill: bool = False) -> None:
        """Ask the helper to quit (or kill it), reap it, and kill what is left of its group."""
        p = self._proc
        if p.poll() is None and not kill:
            try:
                self._write(_REQUEST.pack(QUIT, 0, 0.0))
                p.stdin.close()
                p.wait(timeout=5.0)
            except (OSError, Overrun, RbenchError, subprocess.TimeoutExpired):
                pass
        self._kill()                    # what the helper left running, if anything
        for f in (p.stdin, p.stdout, self._err):
            try:
                f.close()
            except OSError:
                pass

    # -------------------------------------------------------------------- framing
    def _left(self) -> float | None:
        return None if self.deadline is None else max(0.0, self.deadline - time.perf_counter())

    def _read(self, n: int) -> bytes:
        fd, buf = self._proc.stdout.fileno(), bytearray()
        while len(buf) < n:
            ready, _, _ = select.select([fd], [], [], self._left())
            if not ready:
                self._overrun()
            chunk = os.read(fd, n - len(buf))
            if not chunk:
                raise self._died()
            buf += chunk
        return bytes(buf)

    def _write(self, data: bytes) -> None:
        fd, view = self._proc.stdin.fileno(), memoryview(data)
        while view:
            _, ready, _ = select.select([], [fd], [], self._left())
            if not ready:
                self._overrun()
            try:
                view = view[os.write(fd, view):]
            except BrokenPipeError:
                raise self._died() from None

    def _kill(self) -> None:
        """SIGKILL the helper's group (it and anything it started) and reap the helper."""
        self._group.close()
        self._proc.wait()

    def _overrun(self):
        self._kill()
        raise Overrun()

    def _stderr(self) -> str:
        try:
            return lifetime.contents(self._err)
        except (OSError, ValueError):      # closed already
            return ""

    def _died(self) -> RbenchError:
        try:
            code = self._proc.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            self._kill()
            code = self._proc.returncode
        return failure(code, self._stderr())

    def _garbage(self, what: str) -> RbenchError:
        self._kill()
        err = self._stderr().strip()
        return RbenchError(f"rbench_ceres --serve answered a malformed {what}"
                           + (f"; stderr: {err}" if err else ""))

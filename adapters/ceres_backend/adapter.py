"""``--adapter ceres``: Ceres Solver behind rbench's adapter interface.

Ceres has no Python pose-graph factors, so rbench ships a small C++ program,
``rbench_ceres`` (``adapters/ceres_backend/cpp``, linked against Debian's ``libceres-dev``
2.1; ``make ceres`` builds it into ``build/ceres/``), and this adapter runs it as a
subprocess.  ``RBENCH_CERES_HELPER`` overrides the helper's path.  Its only I/O is unnamed
temporary files (:mod:`.lifetime`), handed to it as ``/dev/fd/N``: the graph written with
:func:`rbench.graph.io.writer.write` (g2o: ``EDGE_SE2`` / ``EDGE_SE3:QUAT``, information in g2o's
convention, edges in rbench's edge order) and a JSON spec.  Two ways to run, one per kind
of method:

* **IRLS** (a loss from ``rbench.robust.mapping.map_kernel(kernel, "ceres")``, switchable
  constraints, max-mixture): one ``rbench_ceres GRAPH SPEC OUT`` runs the whole method,
  with an argument list (never a shell) and a timeout of ``options.timeout_s + grace_s``.
  OUT becomes the :class:`~rbench.solve.interface.SolveResult`: poses in ``graph.ids`` order,
  weights in edge order, iterations, the helper's status, ``solver_time_s`` = the
  helper's wall time of its ``ceres::Solve`` call.  With the job's ``on_step`` the spec
  asks for a progress line per iteration on stderr, read and handed on as it comes
  (:func:`_relayed`).
* **Outer loops** (GNC-TLS / GM with every schedule, adaptive-barron, gnc-barron): rbench's
  one implementation, :func:`rbench.robust.gnc.run` / :func:`rbench.robust.adaptive.run` -- the loops
  that also drive the NumPy engine and g2o -- around ``rbench_ceres --serve GRAPH SPEC``,
  started once per solve and kept running (:mod:`.serve`): every inner solve is one
  request (start poses, weights, accepted-step cap, time left) answered by a fresh
  ``ceres::Solve`` on the problem the helper built once, and the outer loop's residuals
  ``x²`` are the helper's, in the convention Ceres minimises.  ``timeout_s`` is one
  deadline over the whole loop; ``solver_time_s`` sums the helper's solves;
  ``extra``: ``setup_s`` (everything before the first request), ``requests``,
  ``round_trip_s`` (what the requests cost beyond their solves), ``solves``.

Either way a helper that overruns ``timeout_s + grace_s`` is killed (its process group)
and the result is ``Status.TIMEOUT`` (initial poses); a crash, a non-zero exit or a
malformed answer raises :class:`rbench.errors.RbenchError` carrying the helper's stderr
(which ``rbench.api.run`` records as a failed run); ``extra["total_time_s"]`` is the
call's wall time including the file I/O and the subprocess.

Nothing outlives the call (:mod:`.lifetime`): the helper and anything it starts run in a
process group that is killed when the call ends -- returned, raised, timed out,
interrupted -- and, by a keeper process, when the calling process ends without running
Python (a sweep's hard limit, SIGKILL of the sweep or of ``rbench run``); its files have
no name, so the kernel frees them with the last process holding them and nothing is left
in ``TMPDIR``.

Conventions in the helper (docs/adapter-ceres.md):

* residual ``options.residual``: ``"g2o"`` = g2o's (SE(2) plain ``(x, y, θ)`` of
  ``E = Z⁻¹ Xi⁻¹ Xj``, θ wrapped; SE(3) translation + quaternion vector part, ``w ≥ 0``),
  with the file's information as written; ``"log"`` (the default) = rbench's
  ``Log(E)`` with the information converted back to it exactly.  Whitened in the cost
  function (``f = Lᵀr``, ``Ω = LLᵀ``), so Ceres' loss sees ``s = x²`` (σ units).
* manifolds: right perturbations ``X Exp(δ)`` for SE(2) and SE(3) (written in the
  helper; Ceres 2.1's quaternion manifolds are left perturbations).
* gauge: ``graph.fixed``, or the first vertex when the graph fixes none (as the NumPy
  engine), held by ``Problem::SetParameterBlockConstant`` -- what Ceres' own
  ``examples/slam/pose_graph_2d`` and ``pose_graph_3d`` do with the first pose (no prior
  residual, the block leaves the linear system); linear solver ``SPARSE_NORMAL_CHOLESKY``
  (SuiteSparse); trust region LM.
* tolerances: ``rel_cost_tol`` -> ``function_tolerance`` (same meaning: |Δcost|/cost);
  ``step_tol`` -> ``parameter_tolerance`` (Ceres' is relative: |Δx| ≤ tol·(|x| + tol));
  ``max_iterations`` -> ``max_num_iterations`` (per Solve call; the outer loops' capped
  solves stop after ``gnc_inner_iterations`` accepted steps); ``timeout_s`` ->
  ``max_solver_time_in_seconds`` (outer loops: the time left at each request).
* Ceres has no Gauss-Newton: ``algorithm="gn"`` is refused.
* the account (``extra``: ``algorithm``, ``max_iterations``, ``rel_cost_tol``, ``step_tol``,
  ``residual``, ``linear_solver``; :func:`options_account`) is the ``ceres::Solver::Options``
  the helper set, read back from them: OUT's ``solver_options`` for a one-shot run, the
  serve mode's options request (the options every solve of the loop is given).
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import select
import subprocess
import time
from pathlib import Path

import numpy as np

from rbench.robust import gnc, switchable
from rbench.solve.backend import Backend
from rbench.solve.interface import (NATIVE, OUTER_LOOP, Availability, Capabilities, Job,
                                    Killed, SolveOptions, SolveResult, Status, Support,
                                    solver_account)
from rbench.errors import ConfigError, RbenchError
from rbench.graph.io import writer
from rbench.robust.mapping import map_kernel
from rbench.graph.model import EdgeKind, PoseGraph

from . import lifetime
from .serve import EVALUATE, SOLVE, Overrun, Server, failure

HELPER_ENV = "RBENCH_CERES_HELPER"
REPO_ROOT = Path(__file__).resolve().parents[2]
DEFAULT_HELPER = REPO_ROOT / "build" / "ceres" / "rbench_ceres"
NOT_BUILT = "rbench_ceres helper not built: run `make ceres` (needs libceres-dev)"
#: the helper interface this adapter speaks (``rbench_ceres --version``'s second word);
#: 2: ``--serve`` and no C++ GNC loop; 3: the helper reads back the Solver::Options it sets
#: (OUT's ``solver_options``, the serve mode's options request); 4: the switches clamped by
#: their retraction (Vertigo's algorithm) instead of bounds; 5: SPEC's ``progress`` (a line on
#: stderr per iteration of a one-shot solve, :data:`PROGRESS`)
HELPER_VERSION = 5
#: what starts the helper's progress lines on stderr (then a JSON object)
PROGRESS = b"rbench_ceres progress "

# Ceres' LM starts at damping 1/initial_trust_region_radius relative to diag(JᵀJ) (its
# default radius 1e4 means 1e-4).  The NumPy engine starts at 1e-6
# (adapters/numpy_irls/solver.py LM_INITIAL_DAMPING); GNC's "restart" schedule runs only a
# few LM iterations per outer iteration, so the starting damping decides how far each gets.
# Matching it keeps the two back-ends' GNC schedules the same algorithm.
INITIAL_TRUST_REGION_RADIUS = 1e6


def helper_path() -> Path:
    """The helper binary: ``$RBENCH_CERES_HELPER`` or ``build/ceres/rbench_ceres``."""
    env = os.environ.get(HELPER_ENV)
    return Path(env) if env else DEFAULT_HELPER


def _run(cmd: list[str], timeout: float | None, files: list,
         on_progress=None) -> subprocess.CompletedProcess | None:
    """Run ``cmd`` (no shell; ``files`` inherited) in a :class:`~.lifetime.Group`, which
    dies with this process; None when it overran ``timeout``, after the whole group -- the
    helper and anything it started -- was killed (SIGKILL).  Killing only the helper could
    leave a child holding the pipes open, and reading them would then block.  Whatever the
    helper leaves running when it exits is killed too.  ``on_progress(dict)``, if given,
    is handed each progress line's object as the helper writes it (:func:`_relayed`)."""
    with lifetime.Group() as group, group.popen(
            cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
            text=on_progress is None, pass_fds=[f.fileno() for f in files]) as p:
        try:
            out, err = p.communicate(timeout=timeout) if on_progress is None \
                else _relayed(p, timeout, on_progress)
        except subprocess.TimeoutExpired:
            group.close()
            p.communicate()
            return None
        except BaseException:               # KeyboardInterrupt: do not leave it running
            group.close()
            raise
    return subprocess.CompletedProcess(cmd, p.returncode, out, err)


def _on_progress(on_step):
    """The helper's progress object -> ``on_step`` (LM's lambda: Ceres' regularizer
    ``1 / trust_region_radius``); None without ``on_step``."""
    if on_step is None:
        return None

    def relay(obj: dict) -> None:
        radius = obj.get("trust_region_radius")
        on_step(int(obj.get("iteration", 0)), float(obj.get("cost", math.nan)),
                1.0 / radius if isinstance(radius, (int, float)) and radius > 0 else math.nan)
    return relay


def _relayed(p: subprocess.Popen, timeout: float | None, on_progress) -> tuple[str, str]:
    """``p``'s stdout and stderr (binary pipes) read until both close, the stderr lines
    that start with :data:`PROGRESS` handed to ``on_progress`` as they come and left out
    of the stderr returned; ``subprocess.TimeoutExpired`` past ``timeout``."""
    end = None if timeout is None else time.monotonic() + timeout
    out_fd, err_fd = p.stdout.fileno(), p.stderr.fileno()
    data = {out_fd: bytearray(), err_fd: bytearray()}
    kept, open_fds = bytearray(), {out_fd, err_fd}
    while open_fds:
        left = None if end is None else end - time.monotonic()
        ready = select.select(list(open_fds), [], [], left)[0] if left is None or left > 0 \
            else []
        if not ready:
            raise subprocess.TimeoutExpired(p.args, timeout)
        for fd in ready:
            chunk = os.read(fd, 65536)
            if not chunk:
                open_fds.discard(fd)
            data[fd] += chunk
        while b"\n" in data[err_fd]:
            line, _, rest = data[err_fd].partition(b"\n")
            data[err_fd] = rest
            if not _progress_line(bytes(line), on_progress):
                kept += line + b"\n"
    p.wait()
    return data[out_fd].decode(), (kept + data[err_fd]).decode("utf-8", "replace")


def _progress_line(line: bytes, on_progress) -> bool:
    """Whether ``line`` is a well-formed progress line (then handed to ``on_progress``)."""
    if not line.startswith(PROGRESS):
        return False
    try:
        obj = json.loads(line[len(PROGRESS):])
    except ValueError:
        return False
    if not isinstance(obj, dict):
        return False
    on_progress(obj)
    return True


#: Ceres' step test as rbench sets it when none is asked (``parameter_tolerance``)
STEP_TOL = 1e-9

CAPABILITIES = Capabilities(
    strategies={**{s: Support(NATIVE) for s in ("irls", *switchable.STRATEGIES)},
                **{s: Support(OUTER_LOOP)
                   for s in ("gnc", "adaptive-barron", "gnc-barron", "*")}},
    kernel=lambda k: map_kernel(k, "ceres"), algorithms=("lm",), residuals=("log", "g2o"),
    options={"residual": "log", "step_tol": STEP_TOL},
    refusals={"algorithm": "ceres: Ceres has no Gauss-Newton minimizer; use algorithm='lm' "
                           "(trust-region Levenberg-Marquardt)",
              "linear_solver": "ceres has no linear_solver option in rbench: it runs "
                               "SPARSE_NORMAL_CHOLESKY"})


#: Ceres' trust-region strategies -> ``SolveOptions.algorithm``
ALGORITHMS = {"LEVENBERG_MARQUARDT": "lm"}


def options_account(opts: dict) -> dict:
    """The adapter's account of a solve (:func:`rbench.solve.interface.solver_account`)
    from the ``ceres::Solver::Options`` the helper read back (its ``solver_options``):
    ``max_num_iterations``, ``function_tolerance`` (max-mixture: its own test's),
    ``parameter_tolerance``, the trust-region strategy, the linear solver."""
    strategy = str(opts["trust_region_strategy_type"])
    return solver_account(algorithm=ALGORITHMS.get(strategy, strategy.lower()),
                          max_iterations=opts["max_num_iterations"],
                          rel_cost_tol=opts.get("mixture_function_tolerance",
                                                opts["function_tolerance"]),
                          step_tol=opts["parameter_tolerance"], residual=opts["residual"],
                          linear_solver=str(opts["linear_solver_type"]))


def base_spec(graph: PoseGraph, robust: np.ndarray, options: SolveOptions) -> dict:
    """The helper spec's keys every mode reads: residual, robust edges, gauge, solver."""
    fixed = graph.fixed if graph.fixed.size else np.array([0])
    solver = {"algorithm": "lm", "max_iterations": int(options.max_iterations),
              "function_tolerance": float(options.rel_cost_tol),
              "parameter_tolerance": float(STEP_TOL if options.step_tol is None
                                           else options.step_tol),
              "max_time_s": None if options.timeout_s is None else float(options.timeout_s),
              "initial_trust_region_radius": INITIAL_TRUST_REGION_RADIUS}
    return {"residual": options.residual,
            "robust": [int(e) for e in np.flatnonzero(robust)],
            "fixed": [int(i) for i in graph.ids[fixed]], "solver": solver}


def helper_spec(job: Job):
    """``(spec, call)``: the JSON spec of the one-shot helper run of ``job`` (IRLS, SC,
    max-mixture) and the library call it stands for."""
    spec = base_spec(job.graph, job.robust, job.options)
    if job.method.strategy in switchable.STRATEGIES:
        return _model_spec(job, spec)
    m = job.mapped
    spec.update(loss={"name": m.name, "args": list(m.args)}, strategy="irls")
    return spec, m.call


def _model_spec(job: Job, spec: dict):
    """Switchable constraints: one clamped switch block and prior residual per robust
    edge (the helper's strategy "sc"); max-mixture: the helper's loss
    ``max_mixture(w, d)`` (one w for all edges)."""
    graph = job.graph
    if job.method.strategy == switchable.MM_STRATEGY:
        w = job.mapped[np.asarray(spec["robust"], np.int64)]
        if w.size and not np.all(w == w[0]):
            raise ConfigError("ceres: max-mixture with per-edge null-hypothesis scales w "
                              "(the file's) is not supported; give one w")
        args = [float(w[0]) if w.size else switchable.MM_DEFAULT_W,
                float(graph.tangent_dim)]
        spec.update(loss={"name": "max_mixture", "args": args}, strategy="irls")
        return spec, f"rbench_ceres MaxMixtureLoss(w={args[0]!r}, d={int(args[1])})"
    p = job.mapped
    fn = p.function
    spec.update(loss={"name": "trivial", "args": []}, strategy="sc",
                robust=[int(e) for e in p.edges],
                switches={"function": fn.name, "lower": fn.lower, "upper": fn.upper,
                          "initial": p.initial.tolist(), "prior": p.prior.tolist(),
                          "information": p.information.tolist()})
    return spec, (f"rbench_ceres SwitchableEdgeCost ({fn.name} switch in "
                  f"[{fn.lower!r}, {fn.upper!r}]) + SwitchPriorCost")


class CeresAdapter(Backend):
    """``--adapter ceres``.

    Parameters
    ----------
    helper : path, optional
        The ``rbench_ceres`` binary (default: :func:`helper_path`, looked up per call).
    grace_s : float
        Seconds the subprocess may run beyond ``options.timeout_s`` (reading the graph,
        building the problem, writing the result) before it is killed.
    """

    name = "ceres"

    def __init__(self, helper: str | os.PathLike | None = None, grace_s: float = 30.0):
        self._helper = Path(helper) if helper is not None else None
        self.grace_s = float(grace_s)

    @property
    def helper(self) -> Path:
        return self._helper if self._helper is not None else helper_path()

    # ------------------------------------------------------------------ protocol
    def available(self) -> Availability:
        exe = self.helper
        if not (exe.is_file() and os.access(exe, os.X_OK)):
            where = f" ({HELPER_ENV}={exe})" if os.environ.get(HELPER_ENV) and \
                self._helper is None else f" (looked for {exe})"
            return Availability(False, NOT_BUILT + where)
        try:
            p = subprocess.run([str(exe), "--version"], capture_output=True, text=True,
                               timeout=30)
        except (OSError, subprocess.TimeoutExpired) as exc:
            return Availability(False, f"rbench_ceres helper at {exe} does not run: {exc}")
        words = p.stdout.split()
        if p.returncode != 0 or len(words) < 4 or words[0] != "rbench_ceres":
            msg = (p.stderr or p.stdout).strip().splitlines()
            return Availability(False, f"rbench_ceres helper at {exe} does not run "
                                       f"(exit {p.returncode}): {msg[-1] if msg else ''}; "
                                       "rebuild with `make ceres`")
        if words[1] != str(HELPER_VERSION):
            return Availability(False, f"rbench_ceres helper at {exe} speaks interface "
                                       f"{words[1]}, this adapter {HELPER_VERSION}: rebuild "
                                       "it with `make ceres`")
        sha = hashlib.sha256(exe.read_bytes()).hexdigest()[:16]
        return Availability(True, "", {"ceres": words[3], "helper": str(exe),
                                       "helper_sha256": sha})

    def capabilities(self) -> Capabilities:
        return CAPABILITIES

    def problem(self, job: Job) -> "CeresProblem":
        return CeresProblem(self, job)


class CeresProblem:
    """The job for rbench's Ceres helper: one ``rbench_ceres GRAPH SPEC OUT`` for a native
    method (:meth:`native`), or one ``rbench_ceres --serve`` for rbench's outer loops,
    started on entering and closed (killed on an error) on leaving."""

    def __init__(self, adapter: CeresAdapter, job: Job):
        g = job.graph
        if np.any(g.kind == EdgeKind.PRIOR):
            raise ConfigError("ceres: the helper reads g2o files, which have no prior edges; "
                              f"{g.name or 'this graph'} has "
                              f"{int(np.count_nonzero(g.kind == EdgeKind.PRIOR))}")
        self.exe, self.grace_s, self.job = adapter.helper, adapter.grace_s, job
        if not self.exe.is_file():
            raise RbenchError(NOT_BUILT + f" (looked for {self.exe})")
        self.extra: dict = {}                      # the account: the helper's (options_account)
        self.server = None
        self._solver_s = 0.0
        self._known: dict = {}                       # id(poses) -> (poses, x2)
        self._stack = None

    # ------------------------------------------------------------------ lifetime
    def __enter__(self):
        if self.job.support.how != OUTER_LOOP:
            return self
        import contextlib

        j = self.job
        self._stack = contextlib.ExitStack()
        spec = base_spec(j.graph, j.robust, j.options)
        gf = self._stack.enter_context(lifetime.unnamed())
        sf = self._stack.enter_context(lifetime.unnamed(json.dumps(spec)))
        writer.write(j.graph, lifetime.path(gf), "g2o")
        limit = None if j.deadline is None else j.deadline + self.grace_s
        try:
            self.server = Server(self.exe, gf, sf, j.graph.ids, j.graph.n_edges,
                                 j.x0.shape[1], limit)
            self.extra["setup_s"] = time.perf_counter() - j.t0
            x0 = j.x0
            self._x0 = x0
            self._remember(x0, self.server.request(EVALUATE, x0).x2)
            self.extra.update(options_account(self.server.options(x0)))
        except Overrun:
            self._close(kill=True)
            raise self._killed() from None
        except BaseException:
            self._close(kill=True)
            raise
        return self

    def __exit__(self, exc_type, exc, tb):
        if isinstance(exc, Overrun):
            self._close(kill=True)
            raise self._killed() from None
        self._close(kill=exc is not None)
        self.extra["total_time_s"] = time.perf_counter() - self.job.t0
        return False

    def _close(self, kill: bool) -> None:
        if self.server is not None:
            self.server.close(kill=kill)
            self.extra.update(solves=self.server.solves, requests=self.server.requests,
                              round_trip_s=self.server.round_trip_s)
            self.server = None
        if self._stack is not None:
            self._stack.close()
            self._stack = None

    def _killed(self) -> Killed:
        """The helper was killed for overrunning ``timeout_s + grace_s``."""
        elapsed = time.perf_counter() - self.job.t0
        self.extra["total_time_s"] = elapsed
        return Killed(f"rbench_ceres killed after {elapsed:.3g} s (timeout_s "
                      f"{self.job.options.timeout_s} + grace {self.grace_s} s)")

    # ------------------------------------------------------------------ outer loops
    @property
    def solver_time_s(self) -> float:
        return self._solver_s

    def _remember(self, poses, x2) -> None:
        """x² comes from the helper, in the residual Ceres minimises.  The start's and the
        last reply's are kept (all the loops ask for); other poses are evaluated."""
        for k in [k for k in self._known if k != id(self._x0)]:
            del self._known[k]
        self._known[id(poses)] = poses, x2

    def x2(self, poses):
        hit = self._known.get(id(poses))
        if hit is not None and hit[0] is poses:
            return hit[1]
        return self.server.request(EVALUATE, poses).x2

    def inner(self, x_from, w, cap):
        """One weighted Ceres solve in the helper: what the outer loops drive."""
        left = self.job.time_left()
        if left is not None and left <= 0.0:
            return gnc.Inner(x_from, Status.TIMEOUT, 0, "time limit reached")
        r = self.server.request(SOLVE, x_from, w, cap, left)
        self._solver_s += r.solver_s
        status = r.status
        if not math.isfinite(r.cost) and status in (Status.CONVERGED, Status.MAX_ITERATIONS):
            status = Status.DIVERGED
        self._remember(r.poses, r.x2)
        return gnc.Inner(r.poses, status, r.iterations, r.message)

    # ------------------------------------------------------------------ one-shot
    def native(self) -> SolveResult:
        """IRLS with the mapped Ceres loss, switchable constraints or max-mixture: the whole
        method in one helper run."""
        j = self.job
        spec, call = helper_spec(j)
        if j.on_step is not None:
            spec["progress"] = True
        with lifetime.unnamed() as gf, lifetime.unnamed(json.dumps(spec)) as sf, \
                lifetime.unnamed() as of:                 # graph, spec, result
            writer.write(j.graph, lifetime.path(gf), "g2o")
            limit = None if j.options.timeout_s is None else j.options.timeout_s + self.grace_s
            cmd = [str(self.exe), *(lifetime.path(f) for f in (gf, sf, of))]
            proc = _run(cmd, limit, [gf, sf, of], _on_progress(j.on_step))
            if proc is None:
                raise self._killed()
            if proc.returncode != 0:
                raise failure(proc.returncode, proc.stderr)
            try:
                out = json.loads(lifetime.contents(of))
            except (OSError, ValueError) as exc:
                raise RbenchError(f"rbench_ceres wrote no readable result ({exc}); "
                                  f"stderr: {proc.stderr.strip()}") from None
        res = CeresProblem._result(j.graph, out, call, time.perf_counter() - j.t0,
                                   proc.stderr)
        self.extra["total_time_s"] = res.extra["total_time_s"]
        return res

    # ------------------------------------------------------------------ helpers
    @staticmethod
    def _result(graph: PoseGraph, out, call: str, total: float, stderr: str) -> SolveResult:
        def bad(why: str):
            return RbenchError(f"rbench_ceres wrote a malformed result: {why}"
                               + (f"; stderr: {stderr.strip()}" if stderr.strip() else ""))

        if not isinstance(out, dict):
            raise bad("not a JSON object")
        missing = {"ids", "poses", "weights", "iterations", "status", "solver_time_s",
                   "cost", "solver_options"} - set(out)
        if missing:
            raise bad(f"missing {', '.join(sorted(missing))}")
        try:
            ids = np.asarray(out["ids"], dtype=np.int64)
            poses = np.asarray(out["poses"], dtype=float)
            weights = np.asarray([math.nan if w is None else w for w in out["weights"]],
                                 dtype=float)
            status = Status(out["status"])
            iterations = int(out["iterations"])
            solver_time = float(out["solver_time_s"])
            cost = math.nan if out["cost"] is None else float(out["cost"])
            account = options_account(out["solver_options"])
        except (TypeError, ValueError, KeyError) as exc:
            raise bad(str(exc)) from None
        p = 3 if graph.dim == 2 else 7
        if poses.shape != (graph.n_poses, p) or ids.shape != (graph.n_poses,):
            raise bad(f"poses of shape {poses.shape}, expected {(graph.n_poses, p)}")
        if not np.array_equal(ids, graph.ids):
            order = {int(v): k for k, v in enumerate(ids)}
            try:
                poses = poses[[order[int(v)] for v in graph.ids]]
            except KeyError as exc:
                raise bad(f"vertex id {exc} missing") from None
        if weights.shape != (graph.n_edges,):
            raise bad(f"{weights.size} weights for {graph.n_edges} edges")
        extra = {"total_time_s": total, "library_call": call,
                 "helper_total_time_s": out.get("total_time_s"),
                 "termination": out.get("termination", ""), "solves": out.get("solves"),
                 "ceres_version": out.get("ceres"), **account}
        if "switches" in out:
            extra["switches"] = len(out["switches"])
        message = str(out.get("message", ""))
        if not math.isfinite(cost) and status in (Status.CONVERGED, Status.MAX_ITERATIONS):
            # Ceres' tolerance tests pass on NaN (e.g. "Gradient max norm: nan <= 1e-10")
            status, message = Status.DIVERGED, f"the cost is not finite ({message})"
        return SolveResult(poses=poses, status=status, iterations=iterations,
                           solver_time_s=solver_time, cost=cost, weights=weights,
                           message=message, extra=extra)

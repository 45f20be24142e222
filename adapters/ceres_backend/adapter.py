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
  helper's wall time of its ``ceres::Solve`` call.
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

Conventions in the helper (README "Ceres adapter"):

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
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import subprocess
import time
from pathlib import Path

import numpy as np

from rbench.robust import adaptive, gnc, switchable
from rbench.solve.interface import Availability, SolveOptions, SolveResult, Status, start_poses
from rbench.errors import ConfigError, RbenchError
from rbench.graph.io import writer
from rbench.robust.mapping import library_support, map_adaptive, map_gnc, map_kernel
from rbench.robust.methods import MethodSpec
from rbench.graph.model import EdgeKind, PoseGraph

from . import lifetime
from .serve import EVALUATE, SOLVE, Overrun, Server, failure

HELPER_ENV = "RBENCH_CERES_HELPER"
REPO_ROOT = Path(__file__).resolve().parents[2]
DEFAULT_HELPER = REPO_ROOT / "build" / "ceres" / "rbench_ceres"
NOT_BUILT = "rbench_ceres helper not built: run `make ceres` (needs libceres-dev)"
#: the helper interface this adapter speaks (``rbench_ceres --version``'s second word);
#: 2: ``--serve`` and no C++ GNC loop
HELPER_VERSION = 2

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


def _run(cmd: list[str], timeout: float | None,
         files: list) -> subprocess.CompletedProcess | None:
    """Run ``cmd`` (no shell; ``files`` inherited) in a :class:`~.lifetime.Group`, which
    dies with this process; None when it overran ``timeout``, after the whole group -- the
    helper and anything it started -- was killed (SIGKILL).  Killing only the helper could
    leave a child holding the pipes open, and reading them would then block.  Whatever the
    helper leaves running when it exits is killed too."""
    with lifetime.Group() as group, group.popen(
            cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
            text=True, pass_fds=[f.fileno() for f in files]) as p:
        try:
            out, err = p.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            group.close()
            p.communicate()
            return None
        except BaseException:               # KeyboardInterrupt: do not leave it running
            group.close()
            raise
    return subprocess.CompletedProcess(cmd, p.returncode, out, err)


class CeresAdapter:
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

    def supports(self, method: MethodSpec) -> bool | str:
        return library_support(method, "ceres")

    def solve(self, graph: PoseGraph, method: MethodSpec, options: SolveOptions) -> SolveResult:
        t_start = time.perf_counter()
        ok = self.supports(method)
        if ok is not True:
            raise ConfigError(str(ok))
        if options.algorithm != "lm":
            raise ConfigError("ceres: Ceres has no Gauss-Newton minimizer; use algorithm='lm' "
                              "(trust-region Levenberg-Marquardt)")
        if np.any(graph.kind == EdgeKind.PRIOR):
            raise ConfigError("ceres: the helper reads g2o files, which have no prior edges; "
                              f"{graph.name or 'this graph'} has "
                              f"{int(np.count_nonzero(graph.kind == EdgeKind.PRIOR))}")
        start = graph.replace(poses=start_poses(graph, options))
        exe = self.helper
        if not exe.is_file():
            raise RbenchError(NOT_BUILT + f" (looked for {exe})")
        if method.strategy == "gnc" or method.strategy in adaptive.STRATEGIES:
            return self._outer(graph, start, exe, method, options, t_start)
        spec, call = self._spec(graph, method, options)

        with lifetime.unnamed() as gf, lifetime.unnamed(json.dumps(spec)) as sf, \
                lifetime.unnamed() as of:                 # graph, spec, result
            writer.write(start, lifetime.path(gf), "g2o")
            limit = None if options.timeout_s is None else options.timeout_s + self.grace_s
            t_run = time.perf_counter()
            cmd = [str(exe), *(lifetime.path(f) for f in (gf, sf, of))]
            proc = _run(cmd, limit, [gf, sf, of])
            if proc is None:
                elapsed = time.perf_counter() - t_run
                return self._killed(start, options, call, elapsed, t_start)
            if proc.returncode != 0:
                raise failure(proc.returncode, proc.stderr)
            try:
                out = json.loads(lifetime.contents(of))
            except (OSError, ValueError) as exc:
                raise RbenchError(f"rbench_ceres wrote no readable result ({exc}); "
                                  f"stderr: {proc.stderr.strip()}") from None
        return self._result(graph, out, call, time.perf_counter() - t_start, proc.stderr)

    # ------------------------------------------------------------------ outer loops
    def _outer(self, graph: PoseGraph, start: PoseGraph, exe: Path, method: MethodSpec,
               options: SolveOptions, t_start: float) -> SolveResult:
        """GNC / adaptive Barron: rbench's outer loop (:func:`rbench.robust.gnc.run`,
        :func:`rbench.robust.adaptive.run`) around solves of one ``rbench_ceres --serve``."""
        kernel = method.make_kernel(graph.tangent_dim)
        robust = method.robust_mask(graph)
        if method.strategy == "gnc":
            mapped = map_gnc(kernel, "ceres")
            call = mapped.call
        else:
            call = map_adaptive(kernel, "ceres").call
        deadline = None if options.timeout_s is None else t_start + options.timeout_s
        x0 = np.array(start.poses)
        spec = self._base_spec(graph, robust, options)
        with lifetime.unnamed() as gf, lifetime.unnamed(json.dumps(spec)) as sf:
            writer.write(start, lifetime.path(gf), "g2o")
            limit = None if deadline is None else deadline + self.grace_s
            try:
                server = Server(exe, gf, sf, graph.ids, graph.n_edges, x0.shape[1], limit)
            except Overrun:
                return self._killed(start, options, call, time.perf_counter() - t_start,
                                    t_start)
            setup_s = time.perf_counter() - t_start
            # x² comes from the helper, in the residual Ceres minimises.  The start's and the
            # last reply's are kept (all the loops ask for); other poses are evaluated.
            known: dict = {}                       # id(poses) -> (poses, x2)
            solver_s = [0.0]

            def remember(poses, x2):
                for k in [k for k in known if k != id(x0)]:
                    del known[k]
                known[id(poses)] = poses, x2

            def x2(poses):
                hit = known.get(id(poses))
                if hit is not None and hit[0] is poses:
                    return hit[1]
                return server.request(EVALUATE, poses).x2

            def inner(x_from, w, cap):
                """One weighted Ceres solve in the helper: what the outer loops drive."""
                left = None if deadline is None else deadline - time.perf_counter()
                if left is not None and left <= 0.0:
                    return gnc.Inner(x_from, Status.TIMEOUT, 0, "time limit reached")
                r = server.request(SOLVE, x_from, w, cap, left)
                solver_s[0] += r.solver_s
                status = r.status
                if not math.isfinite(r.cost) and status in (Status.CONVERGED,
                                                            Status.MAX_ITERATIONS):
                    status = Status.DIVERGED
                remember(r.poses, r.x2)
                return gnc.Inner(r.poses, status, r.iterations, r.message)

            try:
                remember(x0, server.request(EVALUATE, x0).x2)
                if method.strategy == "gnc":
                    out = gnc.run(mapped.loss, mapped.threshold ** 2, robust, x0, inner, x2,
                                  method)
                    extra = {"gnc_outer_iterations": out.outer_iterations,
                             "gnc_mu_final": out.mu, "gnc_schedule": method.gnc_schedule}
                else:
                    out = adaptive.run(method, float(kernel.threshold), graph.tangent_dim,
                                       robust, x0, inner, x2)
                    extra = out.extra()
            except Overrun:                     # killed already
                server.close(kill=True)
                return self._killed(start, options, call, time.perf_counter() - t_start,
                                    t_start)
            except BaseException:               # a crash, KeyboardInterrupt: no lingering
                server.close(kill=True)
                raise
            server.close()
        status, message = out.status, out.message
        if not math.isfinite(out.cost) and status in (Status.CONVERGED, Status.MAX_ITERATIONS):
            status, message = Status.DIVERGED, f"the cost is not finite ({message})"
        extra.update(total_time_s=time.perf_counter() - t_start, library_call=call,
                     residual=options.residual, solves=server.solves, setup_s=setup_s,
                     requests=server.requests, round_trip_s=server.round_trip_s)
        return SolveResult(poses=out.poses, status=status, iterations=out.iterations,
                           solver_time_s=solver_s[0], cost=out.cost, weights=out.weights,
                           message=message, log=tuple(out.log), extra=extra)

    def _killed(self, start: PoseGraph, options: SolveOptions, call: str, elapsed: float,
                t_start: float) -> SolveResult:
        """The result of a helper killed for overrunning ``timeout_s + grace_s``."""
        return SolveResult(
            poses=np.array(start.poses), status=Status.TIMEOUT, iterations=0,
            solver_time_s=elapsed, cost=math.nan, weights=None,
            message=f"rbench_ceres killed after {elapsed:.3g} s (timeout_s "
                    f"{options.timeout_s} + grace {self.grace_s} s)",
            extra={"total_time_s": time.perf_counter() - t_start, "library_call": call})

    # ------------------------------------------------------------------ helpers
    @staticmethod
    def _base_spec(graph: PoseGraph, robust: np.ndarray, options: SolveOptions) -> dict:
        """The spec keys every mode reads: residual, robust edges, gauge, solver."""
        fixed = graph.fixed if graph.fixed.size else np.array([0])
        solver = {"algorithm": "lm", "max_iterations": int(options.max_iterations),
                  "function_tolerance": float(options.rel_cost_tol),
                  "parameter_tolerance": float(options.step_tol),
                  "max_time_s": None if options.timeout_s is None else float(options.timeout_s),
                  "initial_trust_region_radius": INITIAL_TRUST_REGION_RADIUS}
        return {"residual": options.residual,
                "robust": [int(e) for e in np.flatnonzero(robust)],
                "fixed": [int(i) for i in graph.ids[fixed]], "solver": solver}

    def _spec(self, graph: PoseGraph, method: MethodSpec, options: SolveOptions):
        kernel = method.make_kernel(graph.tangent_dim)
        spec = self._base_spec(graph, method.robust_mask(graph), options)
        if method.strategy in switchable.STRATEGIES:
            return self._model_spec(graph, method, spec)
        m = map_kernel(kernel, "ceres")
        spec.update(loss={"name": m.name, "args": list(m.args)}, strategy="irls")
        return spec, m.call

    @staticmethod
    def _model_spec(graph: PoseGraph, method: MethodSpec, spec: dict):
        """Switchable constraints: one bounded switch block and prior residual per robust
        edge (the helper's strategy "sc"); max-mixture: the helper's loss
        ``max_mixture(w, d)`` (one w for all edges)."""
        if method.strategy == switchable.MM_STRATEGY:
            w = switchable.mm_null_scale(method, graph)[np.asarray(spec["robust"], np.int64)]
            if w.size and not np.all(w == w[0]):
                raise ConfigError("ceres: max-mixture with per-edge null-hypothesis scales w "
                                  "(the file's) is not supported; give one w")
            args = [float(w[0]) if w.size else switchable.MM_DEFAULT_W,
                    float(graph.tangent_dim)]
            spec.update(loss={"name": "max_mixture", "args": args}, strategy="irls")
            return spec, f"rbench_ceres MaxMixtureLoss(w={args[0]!r}, d={int(args[1])})"
        p = switchable.switch_parameters(method, graph)
        fn = p.function
        spec.update(loss={"name": "trivial", "args": []}, strategy="sc",
                    robust=[int(e) for e in p.edges],
                    switches={"function": fn.name, "lower": fn.lower, "upper": fn.upper,
                              "initial": p.initial.tolist(), "prior": p.prior.tolist(),
                              "information": p.information.tolist()})
        return spec, (f"rbench_ceres SwitchableEdgeCost ({fn.name} switch in "
                      f"[{fn.lower!r}, {fn.upper!r}]) + SwitchPriorCost")

    @staticmethod
    def _result(graph: PoseGraph, out, call: str, total: float, stderr: str) -> SolveResult:
        def bad(why: str):
            return RbenchError(f"rbench_ceres wrote a malformed result: {why}"
                               + (f"; stderr: {stderr.strip()}" if stderr.strip() else ""))

        if not isinstance(out, dict):
            raise bad("not a JSON object")
        missing = {"ids", "poses", "weights", "iterations", "status", "solver_time_s",
                   "cost"} - set(out)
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
        except (TypeError, ValueError) as exc:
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
                 "residual": out.get("residual"), "ceres_version": out.get("ceres")}
        if "switches" in out:
            extra["switches"] = len(out["switches"])
        message = str(out.get("message", ""))
        if not math.isfinite(cost) and status in (Status.CONVERGED, Status.MAX_ITERATIONS):
            # Ceres' tolerance tests pass on NaN (e.g. "Gradient max norm: nan <= 1e-10")
            status, message = Status.DIVERGED, f"the cost is not finite ({message})"
        return SolveResult(poses=poses, status=status, iterations=iterations,
                           solver_time_s=solver_time, cost=cost, weights=weights,
                           message=message, extra=extra)

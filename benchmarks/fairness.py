"""Fairness: each rbench adapter against its library used natively on the same file.

    make bench                                   # part of it, writes benchmarks/fairness.md
    python benchmarks/fairness.py --datasets INTEL-sesync --reps 1

For every dataset and case (``clean``, and ``50%``: 50 % random outliers, seed 1, injected by
:func:`rbench.api.inject`) the graph is written once with :func:`rbench.api.write_graph`
to a temporary g2o file (comment lines -- rbench's header and its ``# rbench:outlier``
labels -- removed: ``gtsam.readG2o`` stops reading a 2D file at the first ``#`` line).  Then,
alternating, minimum solver time of ``--reps`` (outlier cases: ``--outlier-reps``):

* **adapter**: rbench reads that file (:func:`rbench.api.load_graph`) and runs
  ``--adapter gtsam`` / ``--adapter g2o`` with the method (L2, or the robust kernel on the
  loop closures).
* **GTSAM natively**: ``gtsam.readG2o(file, is3D)``, each loop-closure factor's noise model
  wrapped in ``noiseModel.Robust.Create(mEstimator, noise)`` (the mEstimator from
  :func:`rbench.api.map_kernel`, so both runs have the same kernel), the prior of
  GTSAM's ``Pose2SLAMExample_g2o.py`` / ``Pose3SLAMExample_g2o.py`` on the first pose, and
  ``LevenbergMarquardtOptimizer`` with the adapter's tolerances.
* **g2o natively**: ``SparseOptimizer.load(file)``, the first vertex ``set_fixed``, the
  mapped ``RobustKernel*`` on the loop-closure edges, the adapter's algorithm (LM over
  ``BlockSolverSE2/SE3`` + ``LinearSolverEigen*``) and stop test
  (``SparseOptimizerTerminateAction`` with the relative tolerance).

Loop closures are the edges with ``|i - j| != 1`` in both (rbench's rule for a file without
outlier labels).  Same objective: 2D g2o information means the same to rbench, GTSAM and g2o.
In 3D, ``readG2o`` puts g2o's quaternion-part rotation information (4x rbench's, docs/formats.md "Why
not gtsam.readG2o") on GTSAM's rotation vector, so the GTSAM-native run reads a second file
written with rbench's rotation information (the rotation block /4, the cross block /2) --
the objective the GTSAM adapter minimises; g2o reads the ordinary file, whose objective is
the g2o adapter's.  Costs are GTSAM's ½ convention (g2o: ½ robust chi2), gauge factors
included.  ``cost rel diff`` = |adapter - native| / native; ``dpose`` the largest
translation difference between the two final estimates (m).
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks import emit  # noqa: E402  (also when imported as benchmarks.fairness)
from rbench import api  # noqa: E402
from rbench.api import MethodSpec, SolveOptions  # noqa: E402

#: robust kernel per library under outliers: DCS (Φ = χ²₀.₉₉) for GTSAM (the issue's
#: measurement); g2o's RobustKernelDCS is not the canonical DCS (rbench.robust.mapping), so Cauchy.
KERNELS = {"gtsam": "dcs", "g2o": "cauchy"}
CASES = {"clean": 0.0, "50%": 0.5}


# ----------------------------------------------------------------------------- files
def write_plain(graph, path, gtsam_3d: bool = False) -> None:
    """``graph`` as a g2o file without comment lines; ``gtsam_3d``: 3D information in
    rbench's (= GTSAM's) rotation-vector convention instead of g2o's (module doc)."""
    if gtsam_3d and graph.dim == 3:
        graph = graph.replace(information=api.to_tangent(graph.information, 3, "g2o", None,
                                                         None))
    api.write_graph(graph, path, "g2o")
    text = Path(path).read_text()
    Path(path).write_text("".join(line + "\n" for line in text.splitlines()
                                  if line and not line.startswith("#")))


def is_loop(i: int, j: int) -> bool:
    return abs(int(i) - int(j)) != 1


# ----------------------------------------------------------------------------- natives
class NativeRun:
    """A native solve: solver time, ½ cost, iterations, final poses ``{id: pose}``."""

    def __init__(self, solver_time_s, cost, iterations, poses):
        self.solver_time_s, self.cost, self.iterations, self.poses = \
            solver_time_s, cost, iterations, poses


def add_example_prior(graph, initial, dim: int) -> None:
    """The prior on the first pose that GTSAM's own g2o examples add (the gauge), into
    ``graph``: what a GTSAM user solving a g2o file does."""
    import gtsam

    first = min(initial.keys())
    if dim == 2:   # gtsam/examples/Pose2SLAMExample_g2o.py
        prior = gtsam.noiseModel.Diagonal.Variances(gtsam.Point3(1e-6, 1e-6, 1e-8))
        graph.add(gtsam.PriorFactorPose2(first, initial.atPose2(first), prior))
    else:          # gtsam/examples/Pose3SLAMExample_g2o.py
        prior = gtsam.noiseModel.Diagonal.Variances(np.array([1e-6] * 3 + [1e-4] * 3))
        graph.add(gtsam.PriorFactorPose3(first, initial.atPose3(first), prior))


def gtsam_native(path, dim: int, kernel, options: SolveOptions) -> NativeRun:
    """``readG2o`` + robust loop closures + the example's prior + LM (module doc)."""
    import gtsam

    from adapters.gtsam_backend.graph import poses_from_values
    from adapters.gtsam_backend.solve import ABS_ERROR_TOL

    fg, initial = gtsam.readG2o(str(path), dim == 3)
    mest = None
    if kernel is not None and kernel.name != "l2":
        m = api.map_kernel(kernel, "gtsam")
        mest = getattr(gtsam.noiseModel.mEstimator, m.name)(*m.args)
    graph = gtsam.NonlinearFactorGraph()
    Between = gtsam.BetweenFactorPose2 if dim == 2 else gtsam.BetweenFactorPose3
    for k in range(fg.size()):
        f = fg.at(k)
        i, j = f.keys()
        if mest is not None and is_loop(i, j):
            f = Between(i, j, f.measured(), gtsam.noiseModel.Robust.Create(mest, f.noiseModel()))
        graph.add(f)
    add_example_prior(graph, initial, dim)
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(int(options.max_iterations))
    params.setRelativeErrorTol(float(options.rel_cost_tol))
    params.setAbsoluteErrorTol(ABS_ERROR_TOL)    # the adapter's, so relativeErrorTol decides
    params.setErrorTol(0.0)
    opt = gtsam.LevenbergMarquardtOptimizer(graph, initial, params)
    t0 = time.perf_counter()
    result = opt.optimize()
    t = time.perf_counter() - t0
    keys = sorted(result.keys())
    P = poses_from_values(result, dim, len(keys)) if keys == list(range(len(keys))) else None
    return NativeRun(t, float(graph.error(result)), int(opt.iterations()),
                     None if P is None else dict(enumerate(P)))


def g2o_native(path, dim: int, kernel, options: SolveOptions) -> NativeRun:
    """``SparseOptimizer.load`` + fixed first vertex + robust loop closures + LM."""
    import g2opy as g2o

    d = "SE2" if dim == 2 else "SE3"
    linear = getattr(g2o, f"LinearSolverEigen{d}")()
    block = getattr(g2o, f"BlockSolver{d}")(linear)
    algo = g2o.OptimizationAlgorithmLevenberg(block)
    opt = g2o.SparseOptimizer()
    opt.set_algorithm(algo)
    if not opt.load(str(path)):
        raise RuntimeError(f"g2o could not load {path}")
    vertices = opt.vertices()
    first = min(vertices)
    opt.vertex(first).set_fixed(True)
    keep = [linear, block, algo]
    if kernel is not None and kernel.name != "l2":
        m = api.map_kernel(kernel, "g2o")
        rk = getattr(g2o, m.name)(*[float(a) for a in m.args])
        keep.append(rk)
        for e in opt.edges():
            a, b = (v.id() for v in e.vertices())
            if is_loop(a, b):
                e.set_robust_kernel(rk)
    stop = g2o.SparseOptimizerTerminateAction()
    stop.set_gain_threshold(float(options.rel_cost_tol))
    stop.set_max_iterations(2 ** 30)
    opt.add_post_iteration_action(stop)
    opt.initialize_optimization(0)
    t0 = time.perf_counter()
    n = opt.optimize(int(options.max_iterations))
    t = time.perf_counter() - t0
    opt.compute_active_errors()
    cost = 0.5 * float(opt.active_robust_chi2())
    poses = {int(k): np.asarray(opt.vertex(k).get_estimate_data(), float) for k in vertices}
    del keep
    return NativeRun(t, cost, int(n), poses)


NATIVE = {"gtsam": gtsam_native, "g2o": g2o_native}


def gtsam_equality_gauge(graph, kernel, options: SolveOptions) -> float:
    """Solver time of the GTSAM adapter's problem with its former gauge,
    ``NonlinearEqualityPose*`` on the first pose (``graph.build(gauge="equality")``)."""
    import gtsam

    from adapters.gtsam_backend.solve import solve_least_squares

    robust = None
    if kernel is not None and kernel.name != "l2":
        m = api.map_kernel(kernel, "gtsam")
        robust = (getattr(gtsam.noiseModel.mEstimator, m.name)(*m.args), graph.loop_mask)
    return solve_least_squares(graph, options, robust, gauge="equality").solver_time_s


# ----------------------------------------------------------------------------- one row
def compare(library: str, graph, kernel_name: str | None, options: SolveOptions, reps: int,
            tmp: str, with_equality: bool = False) -> dict:
    """Adapter vs native ``library`` on ``graph`` (written to ``tmp``), ``reps`` alternating
    runs each, fastest kept.  ``kernel_name`` None = L2.  ``with_equality`` (GTSAM): also
    time the adapter's former gauge, ``NonlinearEqualityPose*``."""
    plain = os.path.join(tmp, "graph.g2o")
    write_plain(graph, plain)
    native_path = plain
    if library == "gtsam" and graph.dim == 3:
        native_path = os.path.join(tmp, "graph-gtsam.g2o")
        write_plain(graph, native_path, gtsam_3d=True)
    g = api.load_graph(plain)
    method = MethodSpec("l2") if kernel_name is None else \
        MethodSpec.parse(kernel_name, probability=0.99 if kernel_name == "dcs" else None)
    kernel = method.make_kernel(g.tangent_dim) if kernel_name is not None else None
    adapter = api.get_adapter(library)
    best_a = best_n = None
    equality_s = None
    for _ in range(reps):
        a = adapter.solve(g, method, options)
        n = NATIVE[library](native_path, g.dim, kernel, options)
        if best_a is None or a.solver_time_s < best_a.solver_time_s:
            best_a = a
        if best_n is None or n.solver_time_s < best_n.solver_time_s:
            best_n = n
        if with_equality and library == "gtsam":
            t = gtsam_equality_gauge(g, kernel, options)
            equality_s = t if equality_s is None else min(equality_s, t)
    dpose = float("nan")
    if best_n.poses is not None:
        P = np.array([best_n.poses[int(i)] for i in g.ids])
        dpose = float(np.max(np.linalg.norm(P[:, :g.dim] - best_a.poses[:, :g.dim], axis=1)))
    return {"library": library, "method": method.label, "adapter_s": best_a.solver_time_s,
            "native_s": best_n.solver_time_s, "ratio": best_a.solver_time_s / best_n.solver_time_s,
            "adapter_it": best_a.iterations, "native_it": best_n.iterations,
            "adapter_cost": best_a.cost, "native_cost": best_n.cost,
            "cost_rel_diff": abs(best_a.cost - best_n.cost) / abs(best_n.cost),
            "dpose_m": dpose, "status": best_a.status.value, "equality_s": equality_s}


def table(rows) -> str:
    head = ("| dataset | case | library | method | adapter s | native s | ratio | iterations "
            "(adapter / native) | adapter cost | native cost | cost rel diff | dpose m "
            "| equality-gauge s |\n"
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|\n")
    return head + "".join(
        f"| {r['dataset']} | {r['case']} | {r['library']} | {r['method']} | "
        f"{r['adapter_s']:.3f} | {r['native_s']:.3f} | {r['ratio']:.2f} | "
        f"{r['adapter_it']} / {r['native_it']} | {r['adapter_cost']:.6f} | "
        f"{r['native_cost']:.6f} | {r['cost_rel_diff']:.1e} | {r['dpose_m']:.1e} | "
        + ("" if r.get("equality_s") is None else f"{r['equality_s']:.3f}") + " |\n"
        for r in rows)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--datasets", default="INTEL-sesync,M3500,sphere2500")
    ap.add_argument("--cases", default="clean,50%")
    ap.add_argument("--libraries", default="gtsam,g2o")
    ap.add_argument("--reps", type=int, default=3, help="repetitions, clean case")
    ap.add_argument("--outlier-reps", type=int, default=1, help="repetitions, outlier case")
    ap.add_argument("--outlier-iterations", type=int, default=10,
                    help="iteration cap of both runs under outliers (same cap for both)")
    ap.add_argument("--no-equality", action="store_true",
                    help="do not time the GTSAM adapter's former NonlinearEquality gauge")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "fairness.md"))
    args = ap.parse_args(argv)
    args.t0, args.load0 = time.perf_counter(), os.getloadavg()[0]
    rows = []
    for name in args.datasets.split(","):
        clean = api.load_graph(name)
        for case in args.cases.split(","):
            ratio = CASES[case]
            g = api.inject(clean, api.OutlierSpec(ratio=ratio, seed=1)) if ratio else clean
            opts = SolveOptions() if not ratio else \
                SolveOptions(max_iterations=args.outlier_iterations)
            for lib in args.libraries.split(","):
                with tempfile.TemporaryDirectory(prefix="rbench-fair-") as tmp:
                    r = compare(lib, g, KERNELS[lib] if ratio else None, opts,
                                args.outlier_reps if ratio else args.reps, tmp,
                                with_equality=not args.no_equality)
                r.update(dataset=name, case=case)
                rows.append(r)
                print(r, file=sys.stderr, flush=True)
                write_report(rows, args, argv)
    write_report(rows, args, argv)


def write_report(rows, args, argv) -> None:
    head = emit.header("fairness.py", argv, args.t0, args.load0,
                       f"cases {args.cases}; outliers random, seed 1")
    emit.write(args.out, head + "\n\n" + table(rows) +
               "\nadapter s / native s: solver time (GTSAM `optimize()`, g2o `optimize()`), "
               f"minimum of {args.reps} alternating runs (outlier case: {args.outlier_reps}, "
               f"iteration cap {args.outlier_iterations} for all).  Costs: ½ convention, gauge "
               "factors included.  equality-gauge s: the GTSAM adapter's problem with a "
               "`NonlinearEqualityPose*` gauge instead of its prior, same runs.\n")


if __name__ == "__main__":
    main()

"""Clean LM: the NumPy engine against GTSAM used natively, and where a NumPy iteration goes.

    python benchmarks/clean_lm_bench.py                     # writes benchmarks/clean_lm.md
    python benchmarks/clean_lm_bench.py --datasets M3500 --reps 3 --out /tmp/x.md

For each dataset, alternating ``--reps`` times, minimum kept (issue 25's measurement):

* **NumPy**: ``get_adapter('numpy').solve(graph, l2, SolveOptions())``; its solver time
  (the engine's problem set-up, pattern and analysis included; not the driver's checks
  before it, as GTSAM's time leaves out building its graph).
* **GTSAM natively**: ``gtsam.readG2o`` of the same graph written as a plain g2o file (3D:
  with rbench's rotation information, so both minimise one objective; benchmarks/fairness.py),
  the ``PriorFactor`` of GTSAM's ``Pose2SLAMExample_g2o.py`` / ``Pose3SLAMExample_g2o.py`` on
  the first pose, default ``LevenbergMarquardtParams``; time of ``optimize()``.

Then one more NumPy solve with every phase timed (the engine's functions wrapped for that
run only): per iteration, the residuals and cost of each trial point (the step test; an
accepted point's residuals are also the next linearization's), the Jacobians, the assembly
of H and g, the symbolic part (H's pattern and CHOLMOD's analysis, once per solve), the
numeric factorization, the triangular solves, and the rest of the loop.  The floor is one
numeric factorization of the first system (``SPDSolver.factor_only``), the least one LM
iteration can cost.  ``gtsam it @1e-6``: GTSAM's iterations with the NumPy engine's
relative-decrease tolerance (1e-6; GTSAM's default is 1e-5), one untimed run -- the
iteration gap's cause.
"""
from __future__ import annotations

import argparse
import contextlib
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import emit  # noqa: E402
from fairness import write_plain  # noqa: E402
from run import factor_floor  # noqa: E402

from adapters.numpy_irls import solver  # noqa: E402
from rbench import api  # noqa: E402
from rbench.api import MethodSpec, SolveOptions  # noqa: E402
from rbench.numerics.linsolve import SPDSolver  # noqa: E402

DATASETS = "sphere2500,parking-garage,torus3D,M3500,INTEL-sesync,city10000"
#: the per-iteration phases, in the order of the table: (column, what is timed)
PHASES = (("evaluate", "Problem.evaluate"), ("jacobians", "Problem.jacobians"),
          ("assemble", "assemble"), ("symbolic", "Problem.pattern, SPDSolver analysis"),
          ("factor", "SPDSolver numeric factorization"), ("solve", "SPDSolver solve"))


def gtsam_native(path, dim: int, rel_tol: float | None = None):
    """``(seconds, iterations, cost)`` of GTSAM's LM on ``path`` as its examples run it;
    ``rel_tol`` replaces the default relative-error tolerance."""
    import gtsam

    graph, initial = gtsam.readG2o(str(path), dim == 3)
    first = min(initial.keys())
    if dim == 2:   # gtsam/examples/Pose2SLAMExample_g2o.py
        prior = gtsam.noiseModel.Diagonal.Variances(gtsam.Point3(1e-6, 1e-6, 1e-8))
        graph.add(gtsam.PriorFactorPose2(first, initial.atPose2(first), prior))
    else:          # gtsam/examples/Pose3SLAMExample_g2o.py
        prior = gtsam.noiseModel.Diagonal.Variances(np.array([1e-6] * 3 + [1e-4] * 3))
        graph.add(gtsam.PriorFactorPose3(first, initial.atPose3(first), prior))
    params = gtsam.LevenbergMarquardtParams()
    if rel_tol is not None:
        params.setRelativeErrorTol(rel_tol)
    opt = gtsam.LevenbergMarquardtOptimizer(graph, initial, params)
    t0 = time.perf_counter()
    result = opt.optimize()
    return time.perf_counter() - t0, int(opt.iterations()), float(graph.error(result))


def numpy_solve(graph):
    """``(seconds, iterations, cost)`` of the NumPy adapter's clean LM solve."""
    res = api.get_adapter("numpy").solve(graph, MethodSpec("l2"), SolveOptions())
    return res.solver_time_s, res.iterations, float(res.cost)


@contextlib.contextmanager
def phase_clock(spent: dict):
    """Wrap the engine's phases (:data:`PHASES`) so that each call adds its seconds to
    ``spent[column]``; restores them on exit."""
    targets = [(solver.Problem, "evaluate", "evaluate"), (solver.Problem, "jacobians", "jacobians"),
               (solver, "assemble", "assemble"), (solver.Problem, "pattern", "symbolic"),
               (SPDSolver, "_analyze_cholmod", "symbolic"), (SPDSolver, "_analyze_scipy", "symbolic"),
               (SPDSolver, "_numeric", "factor"), (SPDSolver, "_solve_factored", "solve")]
    saved = [(owner, attr, getattr(owner, attr)) for owner, attr, _ in targets]

    def timed(f, column):
        def wrapper(*a, **k):
            t = time.perf_counter()
            try:
                return f(*a, **k)
            finally:
                spent[column] += time.perf_counter() - t
        return wrapper

    try:
        for (owner, attr, column), (_, _, f) in zip(targets, saved):
            setattr(owner, attr, timed(f, column))
        yield spent
    finally:
        for owner, attr, f in saved:
            setattr(owner, attr, f)


def split(graph) -> dict:
    """One NumPy solve with its phases timed: seconds per iteration of each, and of the rest."""
    spent = dict.fromkeys([c for c, _ in PHASES], 0.0)
    with phase_clock(spent):
        total, it, _ = numpy_solve(graph)
    # a pattern built inside Problem.pattern and analysed in SPDSolver is counted once
    out = {c: s / it for c, s in spent.items()}
    out["other"] = (total - sum(spent.values())) / it
    out["per_it"] = total / it
    return out


def measure(name: str, reps: int, tmp: str) -> dict:
    graph = api.load_graph(name)
    path = os.path.join(tmp, f"{name}.g2o")
    write_plain(graph, path, gtsam_3d=True)
    best_n = best_g = None
    for _ in range(reps):
        n, g = numpy_solve(graph), gtsam_native(path, graph.dim)
        best_n = n if best_n is None or n[0] < best_n[0] else best_n
        best_g = g if best_g is None or g[0] < best_g[0] else best_g
    row = {"dataset": name, "dim": graph.dim, "poses": graph.n_poses, "edges": graph.n_edges,
           "numpy_s": best_n[0], "numpy_it": best_n[1], "gtsam_s": best_g[0],
           "gtsam_it": best_g[1], "ratio": best_n[0] / best_g[0],
           "ratio_per_it": (best_n[0] / best_n[1]) / (best_g[0] / best_g[1]),
           "cost_rel_diff": abs(best_n[2] - best_g[2]) / best_g[2],
           "numpy_cost": best_n[2], "gtsam_cost": best_g[2],
           "gtsam_it_tight": gtsam_native(path, graph.dim, 1e-6)[1],
           "floor": factor_floor(graph)}
    row.update(split(graph))
    return row


def tables(rows) -> list[str]:
    """The comparison table and the split table."""
    out = ["| dataset | poses / edges | NumPy it | GTSAM it | GTSAM it @1e-6 | NumPy s | GTSAM s "
           "| ratio | ratio per it | cost rel diff |",
           "|---|---|---|---|---|---|---|---|---|---|"]
    out += [f"| {r['dataset']} | {r['poses']} / {r['edges']} | {r['numpy_it']} | {r['gtsam_it']} "
            f"| {r['gtsam_it_tight']} | {r['numpy_s']:.3f} | {r['gtsam_s']:.3f} | "
            f"**{r['ratio']:.2f}** | {r['ratio_per_it']:.2f} | {r['cost_rel_diff']:.1e} |"
            for r in rows]
    cols = [c for c, _ in PHASES] + ["other", "per_it"]
    out += ["", "NumPy LM, ms per iteration (one instrumented solve; symbolic: once per solve, "
            "spread over its iterations):", "",
            "| dataset | " + " | ".join(cols) + " | floor (1 factorization) | per it / floor |",
            "|---|" + "---|" * (len(cols) + 2)]
    out += [f"| {r['dataset']} | " + " | ".join(f"{1e3 * r[c]:.1f}" for c in cols)
            + f" | {1e3 * r['floor']:.1f} | {r['per_it'] / r['floor']:.1f} |" for r in rows]
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--datasets", default=DATASETS)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "clean_lm.md"))
    a = ap.parse_args(argv)
    if a.reps < 1:
        raise SystemExit(f"error: --reps must be >= 1, got {a.reps}")
    t0, load0 = time.perf_counter(), os.getloadavg()[0]
    rows = []
    with tempfile.TemporaryDirectory(prefix="rbench-cleanlm-") as tmp:
        for name in a.datasets.split(","):
            rows.append(measure(name, a.reps, tmp))
            print(rows[-1], file=sys.stderr, flush=True)
    cond = (f"clean L2 LM, NumPy (adapter solver time, default options) and GTSAM natively "
            f"(optimize(), default LevenbergMarquardtParams) alternating, minimum of {a.reps}")
    return emit.finish("clean_lm_bench.py", argv, t0, load0, cond, tables(rows), Path(a.out))


if __name__ == "__main__":
    sys.exit(main())

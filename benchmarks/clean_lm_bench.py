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

Every NumPy solve has its phases timed (the engine's functions wrapped; the split shown
is the fastest run's): per iteration, the residuals and cost of each trial point (the step test; an
accepted point's residuals are also the next linearization's), the Jacobians, the assembly
of H and g, the symbolic part (H's pattern and CHOLMOD's analysis, once per solve), the
numeric factorization, the triangular solves, and the rest of the loop.  The floor is one
numeric factorization of the first system (``SPDSolver.factor_only``), the least one LM
iteration can cost (at one BLAS thread, as the solve; ``floor, all cores``: the same with
OpenBLAS on every core, what threads would buy); ``factor / GTSAM it`` is the engine's factorization time per iteration
over GTSAM's whole iteration: the ratio the engine would reach if all else were free.
``GTSAM @1e-6``: GTSAM with the NumPy engine's stopping rule
(relative decrease 1e-6, no absolute tolerance; GTSAM's defaults are 1e-5 relative and
1e-5 absolute), a third run in the same alternation -- what the iteration gap owes to the
rule, and GTSAM where its default stops short of the optimum.  ``NumPy it, GTSAM's LM
rules``: the engine's reproduction of GTSAM's LM (:mod:`adapters.numpy_irls.gtsam_lm`:
its damping and convergence test, the engine's tolerance) on the engine's problem, one
untimed run -- what the gap owes to the damping rule.  ``GTSAM: elimination`` and
``linearization``: GTSAM's ``eliminateMultifrontal`` of the first linear system (LM's
default COLAMD ordering) and its ``linearize``, minimum of ``--reps``, at one thread (the
wheel has no TBB): what the engine's factorization floor and its evaluate + Jacobians +
assembly are set against inside GTSAM's iteration.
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
from fairness import add_example_prior, write_plain  # noqa: E402
from run import factor_floor  # noqa: E402

from adapters.numpy_irls import gtsam_lm, solver  # noqa: E402
from rbench import api  # noqa: E402
from rbench.api import MethodSpec, SolveOptions  # noqa: E402

DATASETS = "sphere2500,parking-garage,torus3D,M3500,INTEL-sesync,city10000"
#: the per-iteration phases, in the order of the table: (column, what is timed)
PHASES = (("evaluate", "Problem.evaluate"), ("jacobians", "Problem.jacobians"),
          ("assemble", "assemble"), ("symbolic", "Problem.pattern, SPDSolver.stats analyze_seconds"),
          ("factor", "SPDSolver.stats factor_seconds"), ("solve", "SPDSolver.stats solve_seconds"))


def gtsam_native(path, dim: int, rel_tol: float | None = None):
    """``(seconds, iterations, cost)`` of GTSAM's LM on ``path`` as its examples run it;
    ``rel_tol`` replaces the default relative-error tolerance and turns the absolute one
    off (the NumPy engine's stopping rule)."""
    import gtsam

    graph, initial = gtsam.readG2o(str(path), dim == 3)
    add_example_prior(graph, initial, dim)
    params = gtsam.LevenbergMarquardtParams()
    if rel_tol is not None:
        params.setRelativeErrorTol(rel_tol)
        params.setAbsoluteErrorTol(0.0)
    opt = gtsam.LevenbergMarquardtOptimizer(graph, initial, params)
    t0 = time.perf_counter()
    result = opt.optimize()
    return time.perf_counter() - t0, int(opt.iterations()), float(graph.error(result))


def gtsam_elimination(path, dim: int, reps: int = 3) -> tuple[float, float]:
    """``(eliminate, linearize)`` seconds, minimum of ``reps``: GTSAM's multifrontal
    Cholesky elimination of the first linear system (``eliminateMultifrontal`` with the
    COLAMD ordering LM computes by default) and its linearization, the two parts of a GTSAM
    iteration that the engine's factorization and its evaluate + Jacobians + assembly
    correspond to (the engine's floor against GTSAM's own)."""
    import gtsam

    graph, initial = gtsam.readG2o(str(path), dim == 3)
    add_example_prior(graph, initial, dim)
    lin = graph.linearize(initial)
    ordering = gtsam.Ordering.ColamdGaussianFactorGraph(lin)
    elim, linz = [], []
    for _ in range(reps):
        t = time.perf_counter()
        lin.eliminateMultifrontal(ordering)
        elim.append(time.perf_counter() - t)
        t = time.perf_counter()
        graph.linearize(initial)
        linz.append(time.perf_counter() - t)
    return min(elim), min(linz)


def gtsam_rules_iterations(graph) -> int:
    """Iterations of GTSAM's LM rules reproduced in the engine (:mod:`.gtsam_lm`: lambda*I
    damping from 1e-5, x/÷10, GTSAM's convergence test) at the engine's default tolerance,
    on the engine's problem: the iteration count the engine's own damping rule is
    compared with (untimed)."""
    prob = solver.Problem.from_graph(graph)
    return gtsam_lm.least_squares(prob, graph.poses, lambda x2: (0.5 * x2, np.ones_like(x2)),
                                  SolveOptions()).iterations


def numpy_solve(graph):
    """``(seconds, iterations, cost)`` of the NumPy adapter's clean LM solve."""
    res = api.get_adapter("numpy").solve(graph, MethodSpec("l2"), SolveOptions())
    return res.solver_time_s, res.iterations, float(res.cost)


@contextlib.contextmanager
def phase_clock(spent: dict, problems: list):
    """Wrap the engine's own phases (``Problem.evaluate``, ``jacobians``, ``pattern`` and
    ``assemble``) so that each call adds its seconds to ``spent[column]``, and keep every
    :class:`~adapters.numpy_irls.solver.Problem` built meanwhile in ``problems`` (its
    ``linear.stats`` time the analysis, factorizations and solves); restores them on exit."""
    targets = [(solver.Problem, "evaluate", "evaluate"), (solver.Problem, "jacobians", "jacobians"),
               (solver, "assemble", "assemble"), (solver.Problem, "pattern", "symbolic")]
    saved = [(owner, attr, getattr(owner, attr)) for owner, attr, _ in targets]
    from_graph = solver.Problem.__dict__["from_graph"]

    def timed(f, column):
        def wrapper(*a, **k):
            t = time.perf_counter()
            try:
                return f(*a, **k)
            finally:
                spent[column] += time.perf_counter() - t
        return wrapper

    def kept(cls, *a, **k):
        problems.append(from_graph.__func__(cls, *a, **k))
        return problems[-1]

    try:
        for (owner, attr, column), (_, _, f) in zip(targets, saved):
            setattr(owner, attr, timed(f, column))
        solver.Problem.from_graph = classmethod(kept)
        yield spent
    finally:
        for owner, attr, f in saved:
            setattr(owner, attr, f)
        solver.Problem.from_graph = from_graph


def numpy_split(graph):
    """:func:`numpy_solve` with its phases timed: ``(seconds, iterations, cost, split)``,
    ``split`` the seconds per iteration of each phase, of the rest, of the whole, and the
    number of numeric factorizations (one per iteration, more where LM rejects a step)."""
    spent = dict.fromkeys([c for c, _ in PHASES], 0.0)
    problems: list = []
    with phase_clock(spent, problems):
        total, it, cost = numpy_solve(graph)
    stats = [p.linear.stats for p in problems]
    spent["symbolic"] += sum(st["analyze_seconds"] for st in stats)
    spent["factor"] += sum(st["factor_seconds"] for st in stats)
    spent["solve"] += sum(st["solve_seconds"] for st in stats)
    calls = {"n": sum(st["factor_calls"] for st in stats)}
    out = {c: s / it for c, s in spent.items()}
    out.update(other=(total - sum(spent.values())) / it, per_it=total / it,
               factorizations=calls["n"])
    return total, it, cost, out


def measure(name: str, reps: int, tmp: str) -> dict:
    """One dataset's row; the NumPy side at one BLAS thread, as every ``api.run`` (GTSAM's
    wheel is single-threaded: no TBB)."""
    from threadpoolctl import threadpool_limits

    graph = api.load_graph(name)
    path = os.path.join(tmp, f"{name}.g2o")
    write_plain(graph, path, gtsam_3d=True)
    best = [None, None, None]
    for _ in range(reps):
        with threadpool_limits(limits=1):
            ours = numpy_split(graph)
        runs = (ours, gtsam_native(path, graph.dim), gtsam_native(path, graph.dim, 1e-6))
        best = [r if b is None or r[0] < b[0] else b for r, b in zip(runs, best)]
    n, g, t = best
    with threadpool_limits(limits=1):
        floor = factor_floor(graph)
    g_elim, g_lin = gtsam_elimination(path, graph.dim, reps)
    floor_all = factor_floor(graph)        # every core: what BLAS threads would buy
    row = {"dataset": name, "dim": graph.dim, "poses": graph.n_poses, "edges": graph.n_edges,
           "numpy_s": n[0], "numpy_it": n[1], "gtsam_s": g[0], "gtsam_it": g[1],
           "ratio": n[0] / g[0], "ratio_per_it": (n[0] / n[1]) / (g[0] / g[1]),
           "cost_rel_diff": abs(n[2] - g[2]) / g[2], "numpy_cost": n[2], "gtsam_cost": g[2],
           "tight_s": t[0], "tight_it": t[1], "tight_ratio": n[0] / t[0],
           "tight_cost_rel_diff": abs(n[2] - t[2]) / t[2], "floor": floor, "floor_all": floor_all,
           "gtsam_elim": g_elim, "gtsam_lin": g_lin,
           "rules_it": gtsam_rules_iterations(graph)}
    row.update(n[3])
    return row


def tables(rows) -> list[str]:
    """The comparison table and the split table."""
    out = ["| dataset | poses / edges | NumPy it | NumPy it, GTSAM's LM rules | GTSAM it "
           "| NumPy s | GTSAM s | ratio | ratio per it | cost rel diff | GTSAM @1e-6: it | s "
           "| ratio | cost rel diff |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    out += [f"| {r['dataset']} | {r['poses']} / {r['edges']} | {r['numpy_it']} | "
            f"{r['rules_it']} | {r['gtsam_it']} "
            f"| {r['numpy_s']:.3f} | {r['gtsam_s']:.3f} | **{r['ratio']:.2f}** | "
            f"{r['ratio_per_it']:.2f} | {r['cost_rel_diff']:.1e} | {r['tight_it']} | "
            f"{r['tight_s']:.3f} | {r['tight_ratio']:.2f} | {r['tight_cost_rel_diff']:.1e} |"
            for r in rows]
    cols = [c for c, _ in PHASES] + ["other", "per_it"]
    out += ["", "NumPy LM, ms per iteration of the fastest run (symbolic: once per solve, "
            "spread over its iterations); factorizations: numeric factorizations in the "
            "solve (one per iteration plus one per rejected LM step):", "",
            "| dataset | " + " | ".join(cols) + " | factorizations | floor (1 factorization) "
            "| per it / floor | factor / GTSAM it | floor, all cores | GTSAM: elimination "
            "| linearization | floor / GTSAM elimination |",
            "|---|" + "---|" * (len(cols) + 8)]
    out += [f"| {r['dataset']} | " + " | ".join(f"{1e3 * r[c]:.1f}" for c in cols)
            + f" | {r['factorizations']} | {1e3 * r['floor']:.1f} | "
            f"{r['per_it'] / r['floor']:.1f} | "
            f"{r['factor'] / (r['gtsam_s'] / r['gtsam_it']):.2f} | "
            f"{1e3 * r['floor_all']:.1f} | {1e3 * r['gtsam_elim']:.1f} | "
            f"{1e3 * r['gtsam_lin']:.1f} | {r['floor'] / r['gtsam_elim']:.2f} |" for r in rows]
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
    cond = (f"clean L2 LM, NumPy (adapter solver time, default options, 1 BLAS thread) and GTSAM natively "
            f"(optimize(), default LevenbergMarquardtParams) alternating, minimum of {a.reps}")
    return emit.finish("clean_lm_bench.py", argv, t0, load0, cond, tables(rows), Path(a.out))


if __name__ == "__main__":
    sys.exit(main())

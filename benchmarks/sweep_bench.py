"""Sweep overhead and parallel efficiency, measured side by side in one run.

* Overhead: a sweep of 100 small INTEL runs (5 methods x 20 seeds at 10 % outliers, NumPy
  engine) with ``--jobs 1``; the share of the sweep's wall time spent inside the solvers
  (sum of ``solver_time_s`` over the sweep's wall time).  Goal: >= 90 %.
* Parallel efficiency of ``--jobs 2`` on the same runs, CPU-bound single-threaded runs:
  ``T(jobs 1) / (2 T(jobs 2))`` with one BLAS / OpenMP thread per run in both (``--threads
  1``).  Goal: >= 0.9 (needs an idle 2-core machine; the load average is printed with the
  numbers).  Also printed: the speed-up of ``--jobs 2`` over the default ``--jobs 1``,
  whose runs have both cores' threads (``--threads 2``).
Usage: ``python benchmarks/sweep_bench.py [--runs-per-method 20] [-o benchmarks/sweep.md]``
(``make bench`` runs it).  References are cached before the timed sweeps, as they would be
after a sweep's first instance.
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

from rbench import api

import emit  # benchmarks/emit.py (this script's folder)

METHODS = ("l2", "huber", "cauchy", "dcs", "gnc-tls")


def definition(seeds: int) -> dict:
    return {"name": "overhead", "datasets": ["INTEL-sesync"], "adapters": ["numpy"],
            "seeds": seeds, "outliers": {"ratio": 0.1},
            "methods": [{"name": m} for m in METHODS]}


def timed(spec, jobs: int, threads: int, root: Path):
    store = api.open_store(root / f"jobs{jobs}-threads{threads}.sqlite")
    t0 = time.perf_counter()
    s = api.sweep(spec, store, jobs=jobs, threads=threads)
    wall = time.perf_counter() - t0
    recs = store.records()
    solver = sum(r.solver_time_s or 0.0 for r in recs)
    return dict(jobs=jobs, threads=threads, summary=s, wall=wall, solver=solver, n=len(recs))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs-per-method", type=int, default=20)
    ap.add_argument("-o", "--output", type=Path, default=None)
    args = ap.parse_args(argv)
    spec = api.expand_sweep(definition(args.runs_per_method), "overhead")
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        api.sweep(api.expand_sweep(definition(1), "warm-up"), api.open_store(root / "w.sqlite"))
        t0, load0 = time.perf_counter(), os.getloadavg()[0]
        rows = [timed(spec, j, t, root) for j, t in ((1, 2), (1, 1), (2, 1))]
    default, single, par = rows
    eff = single["wall"] / (2.0 * par["wall"])
    lines = [
        "| jobs | threads per run | runs | failed | sweep wall s | solver s (sum) | "
        "solver share |",
        "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['jobs']} | {r['threads']} | {r['n']} | {r['summary'].failed} | "
                     f"{r['wall']:.1f} | {r['solver']:.1f} | "
                     f"{r['solver'] / r['wall'] / r['jobs']:.3f} |")
    lines += ["", f"Parallel efficiency of `--jobs 2` (one thread per run in both): "
              f"{eff:.3f}; speed-up of `--jobs 2` over the default `--jobs 1` (two threads "
              f"per run): {default['wall'] / par['wall']:.2f}x."]
    return emit.finish("sweep_bench.py", argv, t0, load0,
                       f"{par['n']} runs: INTEL-sesync, 10 % random outliers, "
                       f"{', '.join(METHODS)} x {args.runs_per_method} seeds, NumPy engine",
                       lines, args.output)


if __name__ == "__main__":
    sys.exit(main())

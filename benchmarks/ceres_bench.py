"""Ceres adapter vs the NumPy engine (and GTSAM, g2o where installed), side by side.

    RBENCH_DATA_PATH=/work/shared/datasets .venv/bin/python benchmarks/ceres_bench.py
    python benchmarks/ceres_bench.py --datasets M3500 --sections clean --reps 3

Sections: ``clean`` (L2 LM on the clean graph) and ``gnc`` (GNC-TLS, default ``restart``
schedule, at 50 % random outliers, seed 1).  Per run: the adapter's own solver time
(``SolveResult.solver_time_s``; Ceres: the helper's wall time of its ``ceres::Solve``
calls) and the total wall time of ``adapter.solve`` (Ceres: including writing the g2o
file, the subprocess and reading its output), minimum over ``--reps``; ATE against the
reference (ground truth, else the clean L2 optimum), and precision / recall of the outlier
detection.  Prints a markdown table; writes nothing.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rbench import api, metrics, registry  # noqa: E402
from rbench.adapter import SolveOptions, get_adapter  # noqa: E402
from rbench.methods import MethodSpec  # noqa: E402
from rbench.outliers import OutlierSpec, inject  # noqa: E402

GNC_TIMEOUT_S = 300.0


def adapters(names):
    out = {}
    for n in names:
        try:
            out[n] = get_adapter(n)
        except Exception as exc:  # not installed / not built: listed, not fatal
            print(f"<!-- adapter {n} skipped: {exc} -->", file=sys.stderr)
    return out


def measure(adapter, graph, method, options, reps):
    best, best_total = None, None
    for _ in range(reps):
        t0 = time.perf_counter()
        r = adapter.solve(graph, method, options)
        total = time.perf_counter() - t0
        if best is None or total < best_total:
            best, best_total = r, total
    return best, best_total


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--datasets", default="M3500,sphere2500")
    ap.add_argument("--sections", default="clean,gnc")
    ap.add_argument("--adapters", default="numpy,ceres,gtsam,g2o")
    ap.add_argument("--reps", type=int, default=1)
    ap.add_argument("--gtsam-gnc", action="store_true",
                    help=f"also run GTSAM's GncLMOptimizer (does not finish in "
                         f"{GNC_TIMEOUT_S:.0f} s on these sets)")
    args = ap.parse_args(argv)
    ads = adapters(args.adapters.split(","))
    rows = []
    for name in args.datasets.split(","):
        clean = registry.load_dataset(name)
        ref, ref_kind = api.reference(clean)
        for section in args.sections.split(","):
            if section == "clean":
                g, method, opts = clean, MethodSpec("l2"), SolveOptions()
            else:
                g = inject(clean, OutlierSpec(ratio=0.5, seed=1))
                method, opts = MethodSpec.parse("gnc-tls"), SolveOptions(timeout_s=GNC_TIMEOUT_S)
            for an, a in ads.items():
                if section == "gnc" and an == "gtsam" and not args.gtsam_gnc:
                    continue
                if a.supports(method) is not True:
                    continue
                try:
                    r, total = measure(a, g, method, opts, args.reps)
                except Exception as exc:
                    rows.append((name, section, an, "error", f"{type(exc).__name__}: {exc}"))
                    continue
                ate = metrics.ate(g.dim, r.poses, ref).trans_rmse_m
                pr = ""
                if section == "gnc" and r.weights is not None:
                    d = metrics.detection(g.is_outlier, r.weights, mask=g.loop_mask)
                    pr = f"{d.precision:.4f} / {d.recall:.4f}"
                helper = r.extra.get("helper_total_time_s")
                rows.append((name, section, an, r.status.value,
                             f"{r.solver_time_s:.2f}", f"{total:.2f}",
                             "" if helper is None else f"{helper:.2f}",
                             str(r.iterations), f"{ate:.4f}", pr, ref_kind))
                print(f"  {rows[-1]}", file=sys.stderr, flush=True)
    print("| dataset | run | adapter | status | solver s | total s | helper s | iterations "
          "| ATE m | P / R | reference |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for row in rows:
        print("| " + " | ".join(row) + " |" if len(row) > 5 else
              f"| {row[0]} | {row[1]} | {row[2]} | {row[3]} | {row[4]} | | | | | | |")
    print("\nsolver s: the adapter's solver time (Ceres: its Solve calls); total s: the "
          "adapter.solve call (Ceres: + g2o file, subprocess, JSON); helper s: the helper "
          "process's own run (parse, build, solve, write).")


if __name__ == "__main__":
    main()

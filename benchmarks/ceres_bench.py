"""Ceres adapter vs the NumPy engine (and GTSAM, g2o where installed), side by side.

    .venv/bin/python benchmarks/ceres_bench.py -o benchmarks/libraries_clean.md --sections clean
    python benchmarks/ceres_bench.py --datasets M3500 --sections clean --reps 3

Sections: ``clean`` (L2 LM on the clean graph) and ``gnc`` (GNC-TLS, default ``restart``
schedule, at 50 % random outliers, seed 1).  Per run: the adapter's own solver time
(the run record's ``solver_time_s``; Ceres: the helper's wall time of its ``ceres::Solve``
calls) and the total wall time of the run (``api.execute``: the adapter's solve -- Ceres:
including writing the g2o file, the subprocess and reading its output -- and the metrics),
minimum over ``--reps``; ATE against the
reference (ground truth, else the clean L2 optimum), and precision / recall of the outlier
detection.  Prints a markdown table; writes nothing.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rbench import api  # noqa: E402
import emit  # noqa: E402  (benchmarks/emit.py)
from run import Instance  # noqa: E402  (benchmarks/run.py)

GNC_TIMEOUT_S = 300.0


def adapters(names):
    out = {}
    for n in names:
        try:
            out[n] = api.get_adapter(n)
        except Exception as exc:  # not installed / not built: listed, not fatal
            print(f"<!-- adapter {n} skipped: {exc} -->", file=sys.stderr)
    return out


def measure(inst, adapter, method, options, reps):
    """The run record with the shortest total time (``api.execute``: the adapter's solve,
    metrics) over ``reps`` runs, and that time."""
    best, best_total = None, None
    for _ in range(reps):
        t0 = time.perf_counter()
        r = inst.run(adapter, method, options)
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
    ap.add_argument("-o", "--output", type=Path, default=None)
    args = ap.parse_args(argv)
    t0, load0 = time.perf_counter(), os.getloadavg()[0]
    ads = adapters(args.adapters.split(","))
    rows = []
    for name in args.datasets.split(","):
        for section in args.sections.split(","):
            if section == "clean":
                inst, method, opts = Instance(name), api.MethodSpec("l2"), api.SolveOptions()
            else:
                inst = Instance(name, 0.5)
                method = api.MethodSpec.parse("gnc-tls-restart")
                opts = api.SolveOptions(timeout_s=GNC_TIMEOUT_S)
            for an, a in ads.items():
                if section == "gnc" and an == "gtsam" and not args.gtsam_gnc:
                    continue
                if a.supports(method) is not True:
                    continue
                try:
                    r, total = measure(inst, an, method, opts, args.reps)
                except Exception as exc:
                    rows.append((name, section, an, "error", f"{type(exc).__name__}: {exc}"))
                    continue
                pr = "" if section != "gnc" or r.precision is None else \
                    f"{r.precision:.4f} / {r.recall:.4f}"
                helper = r.extra.get("helper_total_time_s")
                rows.append((name, section, an, r.status, f"{r.solver_time_s:.2f}",
                             f"{total:.2f}", "" if helper is None else f"{helper:.2f}",
                             str(r.iterations), f"{r.ate_trans_m:.4f}", pr, r.reference))
                print(f"  {rows[-1]}", file=sys.stderr, flush=True)
    body = ["| dataset | run | adapter | status | solver s | total s | helper s | iterations "
            "| ATE m | P / R | reference |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    body += ["| " + " | ".join(row) + " |" if len(row) > 5 else
             f"| {row[0]} | {row[1]} | {row[2]} | {row[3]} | {row[4]} | | | | | | |"
             for row in rows]
    body += ["", "solver s: the adapter's solver time (Ceres: its Solve calls); total s: the "
             "adapter.solve call (Ceres: + g2o file, subprocess, JSON); helper s: the helper "
             "process's own run (parse, build, solve, write)."]
    return emit.finish("ceres_bench.py", argv, t0, load0,
                       f"{args.sections}: clean L2 LM; GNC-TLS restart schedule at 50 % random "
                       f"outliers, seed 1, time limit {GNC_TIMEOUT_S:.0f} s; minimum of "
                       f"{args.reps}", body, args.output)


if __name__ == "__main__":
    sys.exit(main())

"""GNC: exact GTSAM schedule -- the NumPy engine's ``--gnc-schedule gtsam``
(rbench.robust.gnc.run_gtsam around GTSAM's LM, adapters/numpy_irls/gtsam_lm.py) against GTSAM's
own ``GncLMOptimizer`` on the same corrupted instances (random outliers, seed 1), GNC-TLS
with default parameters: ATE against the clean L2 optimum, outliers accepted (weight > 1/2), inliers rejected, whether
the two final inlier sets are equal, the largest pose-coordinate difference between the two
solutions, GNC outer / total inner LM iterations, solver time.

Usage: ``python benchmarks/gnc_exact_bench.py [-o benchmarks/gnc_exact.md] [--cases
INTEL-sesync:0.5 M3500:0.1 ...] [--timeout S]``; runs that hit the time limit are reported as
such (without an ATE: GTSAM's adapter then returns the initial poses).  The load average
is printed with the numbers (timings on a busy machine are upper bounds).
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

from emit import finish
from rbench import api
from rbench.api import MethodSpec, OutlierSpec

CASES = ("INTEL-sesync:0.5", "M3500:0.1", "sphere2500:0.1", "M3500:0.5")
ADAPTERS = (("numpy", "NumPy, gtsam schedule"), ("gtsam", "GTSAM GncLMOptimizer"))


def run_case(dataset: str, ratio: float, timeout_s: float) -> list[str]:
    outs = {}
    for adapter, _ in ADAPTERS:
        spec = api.RunSpec(dataset=dataset, outliers=OutlierSpec(ratio=ratio, seed=1),
                           method=MethodSpec.parse("gnc-tls", gnc_schedule="gtsam"),
                           adapter=adapter, reference="clean-l2-optimum",
                           options=api.SolveOptions(timeout_s=timeout_s))
        outs[adapter] = api.run(spec)
    res = {a: o.result for a, o in outs.items()}
    done = all(r is not None and r.weights is not None and r.status.value == "converged"
               for r in res.values())
    same = dpose = "-"
    if done:
        same = "yes" if np.array_equal(res["numpy"].weights > 0.5,
                                       res["gtsam"].weights > 0.5) else "no"
        dpose = f"{np.max(np.abs(res['numpy'].poses - res['gtsam'].poses)):.1e}"
    rows = []
    for adapter, label in ADAPTERS:
        rec = outs[adapter].record
        if adapter == "numpy":
            outer = rec.extra.get("gnc_outer_iterations")
            inner = rec.iterations
        else:
            outer, inner = rec.iterations, rec.extra.get("inner_iterations")
        f = lambda v, fmt="{:.3f}": "-" if v is None else fmt.format(v)  # noqa: E731
        # a GTSAM run stopped by the time limit returns the initial poses: no ATE to show
        ate = None if rec.status == "timeout" else rec.ate_trans_m
        rows.append("| " + " | ".join([
            dataset, f"{ratio:.0%}", label, rec.status, f(ate),
            f(rec.fn, "{:d}"), f(rec.fp, "{:d}"), same, dpose, f(outer, "{}"),
            f(inner, "{}"), f(rec.solver_time_s, "{:.1f}")]) + " |")
        print(rows[-1], flush=True)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", type=Path, default=None)
    ap.add_argument("--cases", nargs="+", default=list(CASES),
                    help="DATASET:RATIO, e.g. M3500:0.1")
    # GncLMOptimizer on M3500 at 50 % needs far more than 600 s (BENCHMARKS.md)
    ap.add_argument("--timeout", type=float, default=2400.0)
    args = ap.parse_args(argv)
    t0, load0 = time.perf_counter(), os.getloadavg()[0]
    rows = ["| dataset | outliers | solver | status | ATE vs clean optimum (m) | "
            "outliers accepted | inliers rejected | same inlier set | max pose diff | "
            "GNC outer | inner LM | solver time (s) |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for case in args.cases:
        ds, ratio = case.rsplit(":", 1)
        rows += run_case(ds, float(ratio), args.timeout)
    return finish("gnc_exact_bench.py", argv, t0, load0,
                  f"GNC-TLS, c̄² = χ²(0.99, d), random outliers seed 1; time limit "
                  f"{args.timeout:g} s per run", rows, args.output)


if __name__ == "__main__":
    sys.exit(main())

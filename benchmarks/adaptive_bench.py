"""Adaptive kernels (rbench.robust.adaptive): adaptive-barron (α from the residuals, Chebrolu et al.
RA-L 2021; at the default c = 1σ and at c = 3σ) and gnc-barron (α annealed from 2 to −10)
against Barron's loss at fixed α (0 and −2, at the same default c = 1σ), Huber, DCS and
GNC-TLS, on INTEL-sesync and M3500 at 10 and
50 % random outliers (seed 0), NumPy engine, default parameters otherwise: ATE, outlier
precision / recall (weight < ½), solver time, final α.

Usage: ``python benchmarks/adaptive_bench.py [-o benchmarks/adaptive.md] [--adapter numpy]
[--datasets ...] [--ratios ...] [--methods ...]``;
the load average is printed with the numbers (timings on a busy machine are upper bounds).
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from emit import finish
from rbench import api

DATASETS = ("INTEL-sesync", "M3500")
RATIOS = (0.1, 0.5)
C = api.ADAPTIVE_DEFAULT_C
METHODS = (("adaptive-barron", {}),
           ("adaptive-barron c=3σ", {"name": "adaptive-barron", "threshold": 3.0}),
           ("gnc-barron", {}),
           ("barron α=0", {"name": "barron", "threshold": C, "params": (("alpha", 0.0),)}),
           ("barron α=−2", {"name": "barron", "threshold": C, "params": (("alpha", -2.0),)}),
           ("huber", {}), ("dcs", {}), ("gnc-tls", {}))


def table(adapter: str, timeout_s: float, datasets=DATASETS, ratios=RATIOS,
          methods=None) -> list[str]:
    rows = ["| dataset | outliers | method | status | ATE (m) | precision | recall | "
            "solver time (s) | final α |", "|---|---|---|---|---|---|---|---|---|"]
    f = lambda v, fmt="{:.3f}": "-" if v is None else fmt.format(v)  # noqa: E731
    for ds in datasets:
        for ratio in ratios:
            for label, kw in METHODS:
                if methods and label not in methods:
                    continue
                kw = dict(kw)
                name = kw.pop("name", label)
                spec = api.RunSpec(dataset=ds, outliers=api.OutlierSpec(ratio=ratio, seed=0),
                                   method=api.MethodSpec.parse(name, **kw), adapter=adapter,
                                   options=api.SolveOptions(timeout_s=timeout_s))
                r = api.run(spec).record
                a = r.extra.get("alpha_final")
                rows.append("| " + " | ".join([
                    ds, f"{ratio:.0%}", label, r.status, f(r.ate_trans_m), f(r.precision),
                    f(r.recall), f(r.solver_time_s, "{:.2f}"), f(a, "{:g}")]) + " |")
                print(rows[-1], flush=True)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", type=Path, default=None)
    ap.add_argument("--adapter", default="numpy")
    ap.add_argument("--timeout", type=float, default=120.0)
    ap.add_argument("--datasets", nargs="+", default=list(DATASETS))
    ap.add_argument("--ratios", nargs="+", type=float, default=list(RATIOS))
    ap.add_argument("--methods", nargs="+", default=None,
                    help="only these rows (labels of METHODS), e.g. adaptive-barron gnc-barron")
    args = ap.parse_args(argv)
    t0, load0 = time.perf_counter(), os.getloadavg()[0]
    rows = table(args.adapter, args.timeout, args.datasets, args.ratios, args.methods)
    return finish("adaptive_bench.py", argv, t0, load0,
                  f"adapter {args.adapter}; c = {C:g}σ for every Barron row unless stated; "
                  f"adaptive-barron α ∈ [−10, 2], τ = 10; gnc-barron 2, 1, then −10 in 6 "
                  f"steps; time limit {args.timeout:g} s per run", rows, args.output)


if __name__ == "__main__":
    sys.exit(main())

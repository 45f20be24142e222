"""The guarded robust start (issue 27): the ``robust-start`` preset against the unguarded
recipe (``gnc-tls-fast-gate`` from ``robust-chordal``), the reference ``gnc-tls`` and ``dcs``
from the file's start, on the same corrupted instances, across outlier models: random,
group, and riSAM's perceptual-aliasing models (close identity outliers, single and in
groups).  ATE against the clean L2 optimum X*; which start the guard chose; whether the
preset is within ``--bound`` metres of the better of ``gnc-tls`` and ``dcs`` (the issue's
goal), and the objective diagnostic of the preset's answer.

Usage: ``python benchmarks/guarded_start_bench.py [-o benchmarks/guarded_start.md]
[--grid DATASET ... [--models M ...] [--ratios R ...] [--seeds S ...]] [--cases INTEL-sesync:0.5:risam-close:1
...] [--timeout S] [--bound M]``.  A case is DATASET:RATIO:MODEL:SEED; ``--grid`` gives
issue 27's: every model at every ratio with seed 1, and at 50 % with seeds 0 and 2 too.  NumPy engine, one run per method and case, each with the
per-run timeout (a timeout is a row, never a gap).
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from emit import finish
from rbench import api
from rbench.api import MethodSpec

MODELS = ("random", "local", "group", "risam-close", "risam-close-groups", "risam-close-mixed")
RATIOS = (0.1, 0.5, 0.8)
CASES = tuple(f"{ds}:{r}:{m}:1" for ds in ("INTEL-sesync", "M3500") for m in ("random", "group", "risam-close", "risam-close-groups")
              for r in (0.1, 0.5))


def grid(datasets, models=MODELS, ratios=RATIOS, seeds=None) -> list[str]:
    """Issue 27's cases on ``datasets``: each model at each ratio with seed 1, and at 50 %
    with seeds 0 and 2 as well (``seeds``: these seeds at every ratio instead)."""
    return [f"{ds}:{r:g}:{m}:{seed}" for ds in datasets for m in models for r in ratios
            for seed in (seeds or ((0, 1, 2) if r == 0.5 else (1,)))]
#: (column, method name, init, preset)
METHODS = (("robust-start", "gnc-tls-fast-gate", "robust-chordal", "robust-start"),
           ("unguarded", "gnc-tls-fast-gate", "robust-chordal", None),
           ("gnc-tls", "gnc-tls", "file", None),
           ("dcs", "dcs", "file", None))


def _run(dataset, outliers, method, init, preset, timeout_s):
    spec = api.RunSpec(dataset=dataset, outliers=outliers, method=MethodSpec.parse(method),
                       adapter="numpy", reference="clean-l2-optimum", preset=preset,
                       options=api.SolveOptions(timeout_s=timeout_s, initial=init))
    return api.run(spec).record


def _ate(rec) -> float | None:
    return rec.ate_trans_m if rec.status in api.OK_STATUSES else None


def _cell(rec) -> str:
    a = _ate(rec)
    t = rec.total_time_s
    if a is None:
        return f"{rec.status} ({t:.0f} s)"
    return f"{a:.3g} ({t:.1f} s)"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", type=Path, default=None)
    ap.add_argument("--cases", nargs="+", default=None)
    ap.add_argument("--grid", nargs="+", default=None, metavar="DATASET")
    ap.add_argument("--models", nargs="+", default=list(MODELS))
    ap.add_argument("--ratios", nargs="+", type=float, default=list(RATIOS))
    ap.add_argument("--seeds", nargs="+", type=int, default=None)
    ap.add_argument("--timeout", type=float, default=300.0)
    ap.add_argument("--bound", type=float, default=0.05,
                    help="metres the preset may be worse than the better of gnc-tls and dcs")
    args = ap.parse_args(argv)
    args.cases = (args.cases or []) + (grid(args.grid, args.models, args.ratios, args.seeds)
                                       if args.grid else [])
    args.cases = args.cases or list(CASES)
    t0, load0 = time.perf_counter(), os.getloadavg()[0]
    rows, held, total = [], 0, 0
    for case in args.cases:
        ds, ratio, model, seed = case.split(":")
        outl = api.outlier_spec(model, ratio=float(ratio), seed=int(seed))
        recs = {col: _run(ds, outl, m, init, preset, args.timeout)
                for col, m, init, preset in METHODS}
        pre = recs["robust-start"]
        others = [a for a in (_ate(recs["gnc-tls"]), _ate(recs["dcs"])) if a is not None]
        best = min(others) if others else None
        mine = _ate(pre)
        ok = None if best is None else (mine is not None and mine <= best + args.bound)
        if ok is not None:
            held, total = held + bool(ok), total + 1
        verdict = api.objective_verdict(pre) or "–"
        rows.append(f"| {ds} | {model} | {float(ratio):g} | {seed} | "
                    + " | ".join(_cell(recs[c]) for c, *_ in METHODS)
                    + f" | {pre.extra.get('guard_start', pre.extra.get('start', '–'))} | "
                    f"{pre.extra.get('answer', '–')} | {verdict} | "
                    + ("–" if ok is None else "yes" if ok else "**no**") + " |")
        print(rows[-1], file=sys.stderr, flush=True)
    body = ["| dataset | model | R | seed | robust-start | unguarded recipe | gnc-tls | dcs | "
            "start chosen | answer kept | preset's objective | within bound |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|", *rows, "",
            f"Cells: ATE (m) against the clean L2 optimum X* (total time of the run). The "
            f"preset is within {args.bound:g} m of the better of gnc-tls and dcs in "
            f"{held} of {total} cases.  Start chosen: the start guard's choice (robust-chordal, "
            f"or the file's, then dcs runs from it); answer kept: the answer guard's -- preset "
            f"(the preset's own), fallback (dcs's from the file's guess) or second (gnc-tls's "
            f"from the file's guess, weighed where either guard doubts the robust start) -- "
            f"by the known inliers' strain and the TLS objective (rbench.run.presets)."]
    return finish("guarded_start_bench.py", argv, t0, load0,
                  f"NumPy engine, per-run timeout {args.timeout:g} s", body, args.output)


if __name__ == "__main__":
    sys.exit(main())

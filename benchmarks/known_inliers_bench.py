"""The known inliers at an answer (issue 27, the answer guard's doubt): how many odometry
edges (and priors) an answer puts outside the chi2(0.99) gate that a loop closure must pass
to count as kept, at the clean L2 optimum X* of each standard dataset and at each branch's
answer on the instances where the guard's other measures could not tell a bent answer
(rbench.run.presets.doubts).

Usage: ``python benchmarks/known_inliers_bench.py [-o benchmarks/known_inliers.md]
[--datasets NAME ...] [--cases DATASET:RATIO:MODEL:SEED ...] [--timeout S]``.  NumPy engine.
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

DATASETS = ("manhattan2d-1k", "INTEL-sesync", "CSAIL", "M3500", "city10000", "sphere2500",
            "parking-garage", "torus3D")
#: the misses of BENCHMARKS.md "Guarded robust start" and instances where the guard is right
CASES = ("CSAIL:0.1:risam-close-groups:0", "CSAIL:0.8:risam-close-groups:0",
         "M3500:0.5:risam-close:1", "manhattan2d-1k:0.5:random:0", "INTEL-sesync:0.5:random:1",
         "M3500:0.5:random:0", "CSAIL:0.5:risam-close:1")
#: (column, method, init): the preset's three branches
BRANCHES = (("recipe", "gnc-tls-fast-gate", "robust-chordal"), ("dcs", "dcs", "file"),
            ("gnc-tls", "gnc-tls", "file"))
TLS = MethodSpec.parse("gnc-tls")


def _run(dataset, outliers, method, init, timeout_s, preset=None):
    return api.run(api.RunSpec(dataset=dataset, outliers=outliers,
                               method=MethodSpec.parse(method), adapter="numpy",
                               reference="clean-l2-optimum", preset=preset,
                               options=api.SolveOptions(timeout_s=timeout_s, initial=init)))


def clean_row(dataset: str, timeout_s: float) -> str:
    out = _run(dataset, None, "l2", "file", timeout_s)
    fit = api.answer_fit(out.graph, out.result.poses)
    return (f"| {dataset} | {fit.known} | {fit.gate:.2f} | {fit.largest:.3g} | {fit.outside} | "
            f"{fit.kept} |")


def case_rows(case: str, timeout_s: float) -> list[str]:
    """Each branch's answer, X*'s, and the preset's own (what it kept, whether it asked)."""
    ds, ratio, model, seed = case.split(":")
    outl = api.outlier_spec(model, ratio=float(ratio), seed=int(seed))
    outs = [(name, _run(ds, outl, method, init, timeout_s)) for name, method, init in BRANCHES]
    last = outs[-1][1]
    rows = [_row(case, name, out) for name, out in outs]
    rows.append(_fit_row(case, "X*", last.graph, last.reference, 0.0))
    pre = _run(ds, outl, "gnc-tls-fast-gate", "robust-chordal", timeout_s, "robust-start")
    e = pre.record.extra
    asked = "second asked" if "answer_second" in e else "no second"
    rows.append(_row(case, f"**robust-start** (kept: {e.get('answer', '–')}; {asked})", pre))
    return rows


def _row(case, name, out) -> str:
    if out.result is None or out.record.status not in api.OK_STATUSES:
        return f"| {case} | {name} | {out.record.status} | – | – | – | – | – |"
    return _fit_row(case, name, out.graph, out.result.poses, out.record.ate_trans_m)


def _fit_row(case, name, graph, poses, ate_m) -> str:
    fit = api.answer_fit(graph, poses)
    tls = api.method_objective(graph, TLS, poses)
    return (f"| {case} | {name} | {ate_m:.3g} | {fit.kept} | {fit.strain:.4g} | {fit.outside} | "
            f"{fit.largest:.3g} | {tls:.5g} |")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", type=Path, default=None)
    ap.add_argument("--datasets", nargs="*", default=list(DATASETS))
    ap.add_argument("--cases", nargs="*", default=list(CASES))
    ap.add_argument("--timeout", type=float, default=120.0)
    args = ap.parse_args(argv)
    t0, load0 = time.perf_counter(), os.getloadavg()[0]
    clean = [clean_row(ds, args.timeout) for ds in args.datasets]
    cases = [r for c in args.cases for r in case_rows(c, args.timeout)]
    body = ["| dataset | known inliers | gate (x^2) | largest x^2 at X* | outside the gate at X* | "
            "loop closures kept |", "|---|---|---|---|---|---|", *clean, "",
            "Clean graphs: the clean L2 optimum X*, its known inliers (odometry and priors: "
            "the edges no method robustifies) against the chi2(0.99) gate of the graph's "
            "dimension.", "",
            "| instance | answer | ATE against X* (m) | loop closures kept | known inliers' "
            "x^2 | outside the gate | largest x^2 | TLS objective |",
            "|---|---|---|---|---|---|---|---|", *cases, "",
            "Instances (DATASET:R:MODEL:SEED): each branch the preset `robust-start` weighs "
            "-- the recipe (gnc-tls-fast-gate from robust-chordal), dcs and gnc-tls from the "
            "file's start --, X* itself, and the preset's own run (the branch it kept, and "
            "whether it asked the second opinion), on the corrupted graph; TLS objective: "
            "gnc-tls's at its default threshold (what the answer guard compares)."]
    return finish("known_inliers_bench.py", argv, t0, load0,
                  f"NumPy engine, per-run timeout {args.timeout:g} s", body, args.output)


if __name__ == "__main__":
    sys.exit(main())

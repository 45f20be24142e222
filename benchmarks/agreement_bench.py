"""Like-for-like on the shipped configs (issue 22's "Done when"): every run of a sweep
config, then, per instance (dataset, outliers, seed) and method run by more than one
adapter, whether every adapter kept the same inlier set (loop closures at final weight
>= 0.5, as precision and recall count them) and how far their costs and ATEs are apart.

Adapters are compared within one residual convention (the record's
``spec.options.residual``: GTSAM, Ceres and the NumPy engine by default use ``log``, g2o its
own chart, ``g2o``): two conventions are two objectives, which under outliers can prefer
different inlier sets (docs/conventions.md), so a g2o row is set apart, not counted as a
disagreement.  The runs are the config's own (``rbench.api.load_sweep``: its options, timeouts and
exclusions), each through ``rbench.api.run`` as a sweep runs it, so a row here is what a
user's report shows.  A method whose adapters disagree is listed with the adapters'
inlier counts and, for GNC's reference loop, whether their first (least-squares) solves
already ended apart (``extra.gnc_first_cost``: the inner LMs parting, docs/crosscheck.md
"Where libraries part").

Usage: ``python benchmarks/agreement_bench.py CONFIG [-o benchmarks/agreement_CONFIG.md]
[--datasets ...] [--ratios ...] [--methods ...]`` (the filters keep a subset of the
config's runs).
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

from emit import finish
from rbench import api

#: a loop closure is kept at or above this final weight (rbench.graph.metrics.detection)
KEPT_WEIGHT = 0.5
#: costs this close (relative) are the same minimum (rbench.graph.crosscheck.COST_RTOL
#: is 1e-6 for tight crosscheck solves; a sweep's default tolerances stop earlier)
COST_RTOL = 1e-4


def instance_key(spec) -> tuple:
    """What two runs must share to be compared: dataset and outlier spec (its seed)."""
    o = spec.outliers
    return spec.dataset, None if o is None else (o.model, o.ratio, o.seed)


def kept(out) -> frozenset | None:
    """Edge indices of the loop closures ``out`` kept (None: no weights, e.g. a failed
    run)."""
    res = out.result
    if res is None or res.weights is None:
        return None
    mask = out.graph.loop_mask & (np.asarray(res.weights) >= KEPT_WEIGHT)
    return frozenset(np.flatnonzero(mask).tolist())


def first_cost(rec) -> float | None:
    first = (rec.extra or {}).get("gnc_first_cost")
    return None if first is None else float(first)


def compare(rows: list[dict]) -> dict:
    """One method on one instance in one residual convention, ``rows`` per adapter:
    ``same`` (every adapter that finished kept one inlier set), the largest symmetric
    difference to the first adapter's set, the relative cost spread, and whether the first
    solves agreed (None: no GNC)."""
    done = [r for r in rows if r["kept"] is not None and r["status"] in api.OK_STATUSES]
    if len(done) < 2:
        return {"same": None, "differ": None, "cost_spread": None, "first_apart": None}
    ref = done[0]
    differ = max(len(r["kept"] ^ ref["kept"]) for r in done[1:])
    costs = [r["cost"] for r in done]
    spread = (max(costs) - min(costs)) / max(abs(min(costs)), 1e-300)
    firsts = [r["first"] for r in done if r["first"] is not None]
    apart = None if len(firsts) < 2 else \
        (max(firsts) - min(firsts)) / max(abs(min(firsts)), 1e-300) > 1e-6
    return {"same": differ == 0, "differ": differ, "cost_spread": spread, "first_apart": apart}


def _num(v, fmt: str) -> str:
    return "–" if v is None else fmt.format(v)


def _adapter_cell(r: dict) -> str:
    """``adapter kept (ATE)``, and the status where the run did not converge."""
    n = "–" if r["kept"] is None else len(r["kept"])
    tail = "" if r["status"] == "converged" else f" {r['status']}"
    return f"{r['adapter']} {n} ({_num(r['ate'], '{:.3g}')}){tail}"


def outliers_text(o) -> str:
    return "clean" if o is None else f"{o[0]} {o[1]:g} s{o[2]}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config")
    ap.add_argument("-o", "--output", type=Path, default=None)
    ap.add_argument("--datasets", nargs="+", default=None)
    ap.add_argument("--ratios", nargs="+", type=float, default=None)
    ap.add_argument("--methods", nargs="+", default=None)
    args = ap.parse_args(argv)
    t0, load0 = time.perf_counter(), os.getloadavg()[0]
    sweep = api.load_sweep(args.config, on_unsupported="skip")
    specs = [s for s in sweep.runs
             if (args.datasets is None or s.dataset in args.datasets)
             and (args.ratios is None or (s.outliers.ratio if s.outliers else 0.0)
                  in args.ratios)
             and (args.methods is None or s.label in args.methods)]
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for i, spec in enumerate(specs, 1):
        out = api.run(spec)
        rec = out.record
        residual = (rec.spec.get("options") or {}).get("residual") or "log"
        groups[(*instance_key(spec), rec.method, residual)].append(
            {"adapter": rec.adapter, "status": rec.status, "kept": kept(out),
             "cost": rec.cost, "ate": rec.ate_trans_m, "first": first_cost(rec),
             "time": rec.solver_time_s})
        print(f"[{i}/{len(specs)}] {spec.dataset} {outliers_text(instance_key(spec)[1])} "
              f"{rec.method} @ {rec.adapter}: {rec.status}, {rec.solver_time_s:.1f} s",
              file=sys.stderr, flush=True)
    body = ["| dataset | outliers | method | residual | adapters: kept (ATE m) | same inlier set "
            "| most differ | cost spread | first solves apart |",
            "|---|---|---|---|---|---|---|---|---|"]
    n_same = n_all = 0
    for (ds, o, method, residual), rows in groups.items():
        c = compare(rows)
        cells = ", ".join(_adapter_cell(r) for r in rows)
        if c["same"] is not None:
            n_all += 1
            n_same += bool(c["same"])
        body.append(
            f"| {ds} | {outliers_text(o)} | {method} | {residual} | {cells} | "
            f"{'–' if c['same'] is None else 'yes' if c['same'] else '**no**'} | "
            f"{'–' if c['differ'] is None else c['differ']} | "
            f"{_num(c['cost_spread'], '{:.1e}')} | "
            f"{'–' if c['first_apart'] is None else 'yes' if c['first_apart'] else 'no'} |")
    body += ["", f"The same inlier set on every adapter that finished: {n_same} of {n_all} "
                 f"(instance, method, residual convention) cells run by more than one adapter "
                 f"(a row with one adapter is alone in its convention: `–`).  Kept: loop closures "
                 f"at final weight >= {KEPT_WEIGHT:g}; cost spread: (max - min) / min of the "
                 f"adapters' final costs (each in its own residual convention); first solves "
                 f"apart: GNC's reference loop, first least-squares solves more than 1e-6 "
                 f"apart relatively."]
    return finish("agreement_bench.py", argv, t0, load0,
                  f"config {sweep.name}: its own options, {len(specs)} runs", body, args.output)


if __name__ == "__main__":
    sys.exit(main())

"""GNC: fast at equal accuracy -- candidate GNC-TLS schedules of the NumPy engine against
the ``gtsam`` schedule (``GncLMOptimizer``'s result, BENCHMARKS.md "GNC: exact GTSAM
schedule") on the same corrupted instances: ATE against the clean L2 optimum, outliers
accepted (weight > 1/2), inliers rejected, whether the final inlier set is the
reference's, solver time and the reference's time over the candidate's.

Usage: ``python benchmarks/gnc_fast_bench.py [-o benchmarks/gnc_fast.md] [--cases
INTEL-sesync:0.1:random:1 M3500:0.5:group:2 ...] [--candidates fast restart:3 ...]
[--timeout S]``.  A case is DATASET:RATIO[:MODEL[:SEED]] (model random, seed 1 by
default); a candidate is SCHEDULE[:VALUE][,mu0=gate][,init=STRATEGY], VALUE being
``gnc_inner_tol`` for ``fast`` and ``gnc_inner_iterations`` for the others, ``mu0`` the
``gnc_mu0`` and ``init`` the initial guess (``--init``; its time is the ``init (s)``
column, and ``total / time`` compares the reference's solver time with the candidate's
init + solver time).  The reference results are cached
in ``$RBENCH_GNCFAST_CACHE`` (default ``/tmp/gncfast_cache``), one JSON file per instance,
because the ``gtsam`` schedule takes minutes per instance.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from emit import finish
from rbench import api
from rbench.api import MethodSpec, OutlierSpec

CASES = tuple(f"{ds}:{r}:random:{s}" for ds in ("INTEL-sesync", "M3500")
              for r in (0.1, 0.5) for s in (1, 2))
CANDIDATES = ("fast", "restart:3", "fast,mu0=gate,init=robust-chordal")


def _run(dataset, outliers, schedule, value, timeout_s, mu0="all", init="file"):
    kw = {"gnc_schedule": schedule, "gnc_mu0": mu0}
    if value is not None:
        kw["gnc_inner_tol" if schedule == "fast" else "gnc_inner_iterations"] = (
            float(value) if schedule == "fast" else int(value))
    spec = api.RunSpec(dataset=dataset, outliers=outliers,
                       method=MethodSpec.parse("gnc-tls", **kw), adapter="numpy",
                       reference="clean-l2-optimum",
                       options=api.SolveOptions(timeout_s=timeout_s, initial=init))
    out = api.run(spec)
    rec, res = out.record, out.result
    inliers = None if res is None or res.weights is None else res.weights > 0.5
    return {"status": rec.status, "ate": rec.ate_trans_m, "accepted": rec.fn,
            "rejected": rec.fp, "time": rec.solver_time_s,
            "outer": rec.extra.get("gnc_outer_iterations"), "iterations": rec.iterations,
            "init_time": rec.init_time_s,
            "inliers": None if inliers is None else np.flatnonzero(inliers).tolist()}


def reference(dataset, outliers, timeout_s, cache: Path):
    key = f"{dataset}_{outliers.model}_{outliers.ratio:g}_{outliers.seed}.json"
    path = cache / key
    if path.exists():
        return json.loads(path.read_text())
    ref = _run(dataset, outliers, "gtsam", None, timeout_s)
    if ref["status"] != "timeout":
        cache.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(ref))
    return ref


def _parse_case(case: str):
    parts = case.split(":")
    ds, ratio = parts[0], float(parts[1])
    model = parts[2] if len(parts) > 2 else "random"
    seed = int(parts[3]) if len(parts) > 3 else 1
    return ds, OutlierSpec(ratio=ratio, seed=seed, model=model)


def _row(ds, o, label, r, same, ratio, total_ratio):
    f = lambda v, fmt="{:.3f}": "-" if v is None else fmt.format(v)  # noqa: E731
    return "| " + " | ".join([
        ds, f"{o.ratio:.0%} {o.model}", str(o.seed), label, r["status"], f(r["ate"]),
        f(r["accepted"], "{:d}"), f(r["rejected"], "{:d}"), same, f(r["outer"], "{}"),
        f(r["iterations"], "{}"), f(r["time"], "{:.1f}"), ratio,
        f(r.get("init_time"), "{:.2f}"), total_ratio]) + " |"


def parse_candidate(cand: str) -> tuple[str, str | None, dict]:
    """``SCHEDULE[:VALUE][,mu0=M][,init=S]`` -> (schedule, value, {mu0, init})."""
    head, *opts = cand.split(",")
    sched, _, value = head.partition(":")
    kw = {}
    for o in opts:
        k, _, v = o.partition("=")
        if k not in ("mu0", "init") or not v:
            raise SystemExit(f"candidate {cand!r}: {o!r} is not mu0=... or init=...")
        kw[k] = v
    return sched, value or None, kw


def run_case(case, candidates, timeout_s, cache) -> list[str]:
    ds, o = _parse_case(case)
    ref = reference(ds, o, timeout_s, cache)
    rows = [_row(ds, o, "gtsam (reference)", ref, "-", "1", "1")]
    print(rows[-1], flush=True)
    for cand in candidates:
        sched, value, kw = parse_candidate(cand)
        r = _run(ds, o, sched, value, timeout_s, **kw)
        same = "-" if r["inliers"] is None or ref["inliers"] is None else (
            "yes" if r["inliers"] == ref["inliers"] else "no")
        ratio = "-" if not r["time"] or ref["time"] is None else f"{ref['time'] / r['time']:.1f}"
        total = (r["time"] or 0.0) + (r.get("init_time") or 0.0)
        tratio = "-" if not total or ref["time"] is None else f"{ref['time'] / total:.1f}"
        rows.append(_row(ds, o, cand.replace(",", ", "), r, same, ratio, tratio))
        print(rows[-1], flush=True)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", type=Path, default=None)
    ap.add_argument("--cases", nargs="+", default=list(CASES),
                    help="DATASET:RATIO[:MODEL[:SEED]], e.g. M3500:0.1:group:2")
    ap.add_argument("--candidates", nargs="+", default=list(CANDIDATES),
                    help="SCHEDULE[:VALUE][,mu0=gate][,init=S], e.g. restart:3, fast:1e-3, "
                         "fast,mu0=gate,init=robust-chordal")
    ap.add_argument("--timeout", type=float, default=1200.0)
    args = ap.parse_args(argv)
    cache = Path(os.environ.get("RBENCH_GNCFAST_CACHE", "/tmp/gncfast_cache"))
    t0, load0 = time.perf_counter(), os.getloadavg()[0]
    rows = ["| dataset | outliers | seed | schedule | status | ATE vs clean optimum (m) | "
            "outliers accepted | inliers rejected | same inlier set as gtsam | GNC outer | "
            "inner iterations | solver time (s) | gtsam time / time | init (s) | "
            "gtsam time / (init + solver time) |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for case in args.cases:
        rows += run_case(case, args.candidates, args.timeout, cache)
    return finish("gnc_fast_bench.py", argv, t0, load0,
                  "NumPy engine, GNC-TLS, c̄² = χ²(0.99, d), odometry known inliers, from the "
                  "dataset's initial poses unless a candidate says init=; reference times "
                  "from the cache where present",
                  rows, args.output)


if __name__ == "__main__":
    sys.exit(main())

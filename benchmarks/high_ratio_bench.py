"""GNC at high outlier ratios: time per iteration of the NumPy engine's GNC-TLS against the
clean solve, and where that time goes.

Two tables:

* **per iteration**: NumPy GNC-TLS (default ``restart`` schedule, c̄² = χ²(0.99, d), odometry
  known inliers) on ``dataset`` clean and with random outliers (seed 1): iterations, solver
  time, time per iteration and its ratio to the clean instance's;
* **orderings**: the first GNC system of each instance (every edge at a positive weight:
  the most fill an iteration meets) factored by CHOLMOD with each fill-reducing ordering the
  installed scikit-sparse exposes, supernodal: analysis seconds, numeric factorization
  seconds (minimum of ``--reps``), non-zeros in L.

``--variant gate`` runs the per-iteration table with GNC-TLS ``fast`` schedule,
``gnc_mu0 = "gate"``, from ``robust-chordal`` initial poses (computed first, not in the
solver time), ratios to the clean instance under the same variant, plus the loop-closure
outlier precision / recall.

Usage: ``python benchmarks/high_ratio_bench.py [-o benchmarks/high_ratio.md] [--cases
M3500:0,M3500:0.5,M3500:0.8,...] [--orderings-only | --no-orderings] [--reps N]
[--variant default|gate]``.  The load average is
printed with the numbers (timings on a busy machine are upper bounds; ratios from one run
are more stable than absolute times).
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from adapters.numpy_irls.normal_equations import assemble  # noqa: E402
from adapters.numpy_irls.solver import Problem  # noqa: E402
from rbench import api  # noqa: E402

import emit  # noqa: E402  (benchmarks/emit.py)

CASES = ("M3500:0", "M3500:0.5", "M3500:0.8", "sphere2500:0", "sphere2500:0.5",
         "sphere2500:0.8")
ORDERINGS = ("amd", "colamd", "metis", "nesdis")


def instance(dataset: str, ratio: float):
    g = api.load_graph(dataset)
    return api.inject(g, api.OutlierSpec(ratio=ratio, seed=1)) if ratio > 0 else g


def first_system(graph):
    """``H`` of the first GNC iteration's pattern (all edges active; unit weights: the
    symbolic work and the supernodal numeric work depend on the pattern only)."""
    prob = Problem.from_graph(graph, "cholmod")
    x2, T, r = prob.evaluate(graph.poses)
    Ji, Jj = prob.jacobians(T, r)
    p = prob.pattern(np.ones(x2.size, bool))
    H, _ = assemble(p, r, Ji, Jj, prob.information)
    H.data[p.diag_slots] += 1e-6 * H.data[p.diag_slots]
    return H


def orderings(H, reps: int) -> list[tuple[str, float, float, int]]:
    from sksparse import cholmod
    rows = []
    for o in ORDERINGS:
        t = time.perf_counter()
        F = cholmod.analyze(H, mode="supernodal", ordering_method=o)
        ta = time.perf_counter() - t
        tf = []
        for _ in range(reps):
            t = time.perf_counter()
            F.cholesky_inplace(H)
            tf.append(time.perf_counter() - t)
        rows.append((o, ta, min(tf), int(F.L().nnz)))
    return rows


VARIANTS = {
    "default": ("file", api.MethodSpec.parse("gnc-tls-restart")),
    "gate": ("robust-chordal", api.MethodSpec.parse("gnc-tls", gnc_schedule="fast",
                                                    gnc_mu0="gate")),
}


def per_iteration(graph, variant: str = "default") -> tuple[str, int, float, str]:
    init, method = VARIANTS[variant]
    start = graph.replace(poses=api.initial_poses(graph, init, True).poses)
    r = api.get_adapter("numpy").solve(start, method, api.SolveOptions())
    d = api.detection(graph.is_outlier, r.weights, mask=graph.loop_mask)
    pr = " / ".join("-" if v is None else f"{v:.3f}" for v in (d.precision, d.recall))
    return r.status.value, r.iterations, r.solver_time_s, pr


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", type=Path)
    ap.add_argument("--cases", default=",".join(CASES))
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--orderings-only", action="store_true")
    ap.add_argument("--no-orderings", action="store_true")
    ap.add_argument("--variant", choices=sorted(VARIANTS), default="default")
    a = ap.parse_args(argv)
    cases = [(c.split(":")[0], float(c.split(":")[1])) for c in a.cases.split(",")]
    t0, load0 = time.perf_counter(), os.getloadavg()[0]
    out = []
    if not a.orderings_only:
        out += [f"Variant {a.variant}: init {VARIANTS[a.variant][0]}, "
                f"{VARIANTS[a.variant][1].to_dict()}.", "",
                "| dataset | outliers | status | iterations | solver s | s per iteration "
                "| ratio to clean | outlier P / R |", "|---|---|---|---|---|---|---|---|"]
        clean: dict[str, float] = {}
        for ds, ratio in cases:
            status, its, s, pr = per_iteration(instance(ds, ratio), a.variant)
            per = s / max(1, its)
            if ratio == 0:
                clean[ds] = per
            rel = f"{per / clean[ds]:.1f}" if ds in clean else "-"
            out.append(f"| {ds} | {ratio:.0%} | {status} | {its} | {s:.2f} | {per:.4f} | {rel} "
                       f"| {pr} |")
            print(out[-1], flush=True)
        out.append("")
    if not a.no_orderings:
        out += ["| dataset | outliers | ordering | analyze s | factor s | nnz(L) |",
                "|---|---|---|---|---|---|"]
    for ds, ratio in ([] if a.no_orderings else cases):
        H = first_system(instance(ds, ratio))
        for o, ta, tf, nnz in orderings(H, a.reps):
            out.append(f"| {ds} | {ratio:.0%} | {o} | {ta:.3f} | {tf:.3f} | {nnz / 1e6:.2f} M |")
            print(out[-1], flush=True)
    emit.finish("high_ratio_bench.py", argv, t0, load0,
                "NumPy GNC-TLS, c̄² = χ²(0.99, d), odometry known inliers, random outliers "
                f"seed 1; orderings: the first GNC system, factor s = min of {a.reps}",
                out, a.output)


if __name__ == "__main__":
    main()

"""Initial guesses (rbench.init.strategies): what each costs, how close it starts, and where
GNC-TLS, DCS and Huber (NumPy engine) end from it.

    nice -n 19 python benchmarks/init_bench.py -o benchmarks/init.md
        [--datasets M3500,... --ratios 0.1,0.5 --inits odometry,robust-chordal
         --methods gnc-tls,gnc-tls-gate --timeout 60]

For M3500, INTEL-sesync and sphere2500 with rbench's random outliers at 10 and 50 %
(``OutlierSpec(ratio, seed=1)``), every graph-based strategy (odometry, spanning-tree,
chordal, robust-chordal at its defaults, and lago in 2D) is timed and judged:

* ``init (s)``: the strategy's own wall time; ``× L2 it.``: that time over one NumPy L2
  Levenberg-Marquardt iteration on the same corrupted graph (solver time of a one-iteration
  solve from the file's poses);
* ``ATE₀``: translation ATE of the initial poses against the clean graph's L2 optimum
  (``--reference clean-l2-optimum``, what every ATE here is measured against);
* gate fractions at the initial poses (:func:`rbench.api.gate_fractions`,
  χ²_d(0.99)): true loop closures over the gate (they start out looking like outliers)
  and injected outliers over it;
* per method (default parameters; ``gnc-tls-gate`` is GNC-TLS with ``gnc_mu0 = "gate"``,
  its first control parameter from the edges inside the threshold at the initial poses, at most 200 iterations, ``--timeout`` per solve): the
  final ATE, loop-closure precision / recall (outliers positive, weight < 0.5) and
  success: the clean inlier set (precision = recall = 1) and an ATE against the clean
  optimum of at most :data:`SUCCESS_FRACTION` of the clean optimum's RMS radius (root
  mean square distance of its positions from their centroid): the method landed on the
  clean optimum.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

from rbench import api
from rbench.api import MethodSpec, SolveOptions
from rbench.errors import ConfigError

import emit  # benchmarks/emit.py (this script's folder)

DATASETS = ("M3500", "INTEL-sesync", "sphere2500")
RATIOS = (0.1, 0.5)
INITS = ("odometry", "spanning-tree", "chordal", "robust-chordal", "lago")
METHODS = {            # column key -> (column title, method name, MethodSpec fields)
    "gnc-tls": ("GNC-TLS", "gnc-tls", {}),
    "gnc-tls-gate": ("GNC-TLS, gnc_mu0 = gate", "gnc-tls", {"gnc_mu0": "gate"}),
    "dcs": ("DCS", "dcs", {}),
    "huber": ("Huber", "huber", {}),
}
SUCCESS_FRACTION = 0.01
"""Success: ATE against the clean optimum <= this fraction of its RMS radius."""


def _fmt(v, spec=".3f"):
    return "–" if v is None else format(v, spec)


def rms_radius(dim: int, poses: np.ndarray) -> float:
    p = np.asarray(poses, dtype=float)[:, :dim]
    return float(np.sqrt(np.mean(np.sum((p - p.mean(0)) ** 2, axis=1))))


def one_l2_iteration(graph) -> float:
    r = api.get_adapter("numpy").solve(graph, MethodSpec("l2"), SolveOptions(max_iterations=1))
    return r.solver_time_s


def rows_for(ds: str, ratio: float, timeout: float, inits, methods) -> list[str]:
    inst = api.build_instance(api.RunSpec(dataset=ds,
                                          outliers=api.OutlierSpec(ratio=ratio, seed=1)))
    g = inst.graph
    ref = api.resolve_reference(inst, "clean-l2-optimum").poses
    radius = rms_radius(g.dim, ref)
    l2_it = one_l2_iteration(g)
    out = []
    for name in inits:
        if name == "lago" and g.dim != 2:
            continue
        try:
            init = api.initial_poses(g, name, labelled=True)
        except ConfigError as exc:              # lago on non-diagonal information
            out.append(f"| {ds} | {ratio:.0%} | {name} | n/a: {exc} |" + " |" * (5 + len(methods)))
            print(out[-1], flush=True)
            continue
        gate = api.gate_fractions(g, init.poses, labelled=True)
        a0 = api.ate(g.dim, init.poses, ref).trans_rmse_m
        cells = []
        start = g.replace(poses=init.poses)
        for m in methods:
            _, label, fields = METHODS[m]
            r = api.get_adapter("numpy").solve(start, MethodSpec.parse(label, **fields),
                                               SolveOptions(max_iterations=200,
                                                            timeout_s=timeout))
            ate = api.ate(g.dim, r.poses, ref).trans_rmse_m
            d = api.detection(g.is_outlier, r.weights, mask=g.loop_mask)
            ok = ("yes" if d.precision == 1 and d.recall == 1
                  and ate <= SUCCESS_FRACTION * radius else "no")
            status = "" if r.status.value == "converged" else f" ({r.status.value})"
            cells.append(f"{ate:.3f}{status} / {_fmt(d.precision)} / {_fmt(d.recall)} / {ok}")
        out.append(f"| {ds} | {ratio:.0%} | {name} | {init.time_s:.3f} | "
                   f"{init.time_s / l2_it:.2f} | {a0:.3f} | "
                   f"{_fmt(gate['true_loops_over_gate'])} | {_fmt(gate['outliers_over_gate'])} | "
                   + " | ".join(cells) + " |")
        print(out[-1], flush=True)
    out.append(f"| {ds} | {ratio:.0%} | *(one L2 iteration {l2_it:.3f} s; clean optimum's "
               f"RMS radius {radius:.1f} m: success ≤ {SUCCESS_FRACTION * radius:.2f} m)* "
               "|" + " |" * (5 + len(methods)))
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("-o", "--output", default="benchmarks/init.md")
    ap.add_argument("--datasets", default=",".join(DATASETS))
    ap.add_argument("--ratios", default=",".join(str(r) for r in RATIOS))
    ap.add_argument("--inits", default=",".join(INITS))
    ap.add_argument("--methods", default=",".join(METHODS),
                    help=f"columns, of {', '.join(METHODS)}")
    ap.add_argument("--timeout", type=float, default=60.0,
                    help="solver time limit per method run (s, default 60)")
    args = ap.parse_args()
    t0, load0 = time.perf_counter(), os.getloadavg()
    methods, inits = args.methods.split(","), args.inits.split(",")
    unknown = sorted(set(methods) - set(METHODS))
    if unknown:
        ap.error(f"unknown --methods {', '.join(unknown)}; known: {', '.join(METHODS)}")
    rows = ["| dataset | outliers | init | init (s) | × L2 it. | ATE₀ (m) | true loops over "
            "gate | outliers over gate | "
            + " | ".join(f"{METHODS[m][0]}: ATE / P / R / success" for m in methods) + " |",
            "|---|---|---|---|---|---|---|---|" + "---|" * len(methods)]
    for ds in args.datasets.split(","):
        for ratio in (float(r) for r in args.ratios.split(",")):
            rows += rows_for(ds, ratio, args.timeout, inits, methods)
    load1 = os.getloadavg()
    head = ["# Initial guess", "",
            f"`python benchmarks/init_bench.py {' '.join(sys.argv[1:])}` "
            f"({os.cpu_count()} cores, {time.strftime('%Y-%m-%d')}); whole run "
            f"{time.perf_counter() - t0:.0f} s; load average (1, 5, 15 min) "
            f"{load0[0]:.1f} {load0[1]:.1f} {load0[2]:.1f} at the start, "
            f"{load1[0]:.1f} {load1[1]:.1f} {load1[2]:.1f} at the end.", "",
            "Random outliers, seed 1; ATE (m) against the clean graph's L2 optimum; P / R: "
            "loop-closure outlier precision / recall; methods at their defaults (NumPy "
            "engine, ≤ 200 iterations); success: P = R = 1 and ATE ≤ 1 % of the clean "
            "optimum's RMS radius (module doc).", ""]
    emit.write(args.output, "\n".join(head + rows) + "\n")


if __name__ == "__main__":
    main()

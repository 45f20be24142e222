"""PCM (rbench.robust.pcm): its steps' times as the loop closures grow, and PCM + GNC-TLS against
GNC-TLS and DCS.

* Scaling: M3500 with a random subset of its 1954 true loop closures plus as many random
  outliers (``rbench.graph.outliers``, seed 0) again (more outliers past 3908), 100 to 10 000 loop
  closures; the odometry check's, the pairwise step's and the clique's times, the
  heuristic's clique against the exact solver's (networkx ``max_weight_clique`` on the
  k-core-pruned graph, in a child process stopped after ``--exact-cap`` seconds).
* Accuracy: M3500 and INTEL-sesync at 10 / 50 / 90 % random outliers (seed 0), NumPy
  engine: ATE, outlier precision / recall, solver time, PCM's time, total time.
  M3500 at 90 % (19 540 loop closures, ~1.5e8 pairs) is left out by default: its pairwise
  step alone takes minutes (``--m3500-90`` adds it).

Usage: ``python benchmarks/pcm_bench.py [-o benchmarks/pcm.md]`` (``make bench`` runs it);
the load average is printed with the numbers (timings on a busy machine are upper bounds).
"""
from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import sys
import time
from pathlib import Path

import numpy as np

from emit import finish
from rbench import api
from rbench.api import MethodSpec, OutlierSpec

SIZES = (100, 300, 1000, 3000, 10000)
METHODS = ("pcm+gnc-tls", "gnc-tls", "dcs")


def scaled_graph(base, n_loops: int, seed: int = 0):
    """``base`` with ``min(L, n/2)`` of its loop closures and random outliers up to ``n``."""
    rng = np.random.default_rng(seed)
    loops = np.flatnonzero(base.loop_mask)
    inl = min(loops.size, n_loops // 2)
    keep = ~base.loop_mask
    keep[rng.choice(loops, inl, replace=False)] = True
    return api.inject(api.drop_rejected(base, keep), OutlierSpec(count=n_loops - inl, seed=seed))


def _exact_child(adj, conn):
    t0 = time.perf_counter()
    size = api.clique_exact(adj).size
    conn.send((size, time.perf_counter() - t0))


def exact_capped(adj, cap_s: float):
    """``(clique size, seconds)`` of the exact solver, or ``(None, cap_s)`` past the cap."""
    parent, child = mp.get_context("fork").Pipe()
    p = mp.get_context("fork").Process(target=_exact_child, args=(adj, child))
    p.start()
    got = parent.recv() if parent.poll(cap_s) else (None, cap_s)
    if p.is_alive():
        p.kill()
    p.join()
    return got


def _row(*cells) -> str:
    return "| " + " | ".join(map(str, cells)) + " |"


def scaling(cap_s: float) -> list[str]:
    base = api.load_graph("M3500")
    rows = ["| loop closures | outliers | candidates | consistent pairs | odometry check (s) | "
            "pairwise (s) | heuristic clique (s) | heuristic size (proven) | exact (s) | "
            "exact size |", "|---|---|---|---|---|---|---|---|---|---|"]
    for n in SIZES:
        g = scaled_graph(base, n)
        c = api.pcm_consistency(g, api.PcmParams())
        t0 = time.perf_counter()
        heur, proven = api.clique_heuristic(c.adj)
        t_heur = time.perf_counter() - t0
        size, t_exact = exact_capped(c.adj, cap_s)
        exact = f"{t_exact:.2f}" if size is not None else f"> {cap_s:.0f} (stopped)"
        rows.append(_row(g.n_loops, g.n_outliers, c.candidates.size,
                         int(np.count_nonzero(c.adj)) // 2, f"{c.odom_time_s:.3f}",
                         f"{c.pairwise_time_s:.2f}", f"{t_heur:.3f}",
                         f"{heur.size} ({'yes' if proven else 'no'})", exact, size or "-"))
        print(rows[-1], flush=True)
    return rows


def accuracy(cases) -> list[str]:
    rows = ["| dataset | outliers | method | status | ATE (m) | precision | recall | "
            "PCM rejected | PCM time (s) | solver time (s) | total (s) |",
            "|---|---|---|---|---|---|---|---|---|---|---|"]
    f = lambda v, fmt="{:.3f}": "-" if v is None else fmt.format(v)  # noqa: E731
    for ds, ratio in cases:
        for m in METHODS:
            spec = api.RunSpec(dataset=ds, outliers=OutlierSpec(ratio=ratio, seed=0),
                               method=MethodSpec.parse(m), adapter="numpy",
                               options=api.SolveOptions(timeout_s=600))
            r = api.run(spec).record
            rows.append(_row(ds, f"{ratio:.0%}", m, r.status, f(r.ate_trans_m), f(r.precision),
                             f(r.recall), f(r.prefilter_rejected, "{}"),
                             *(f(v, "{:.2f}") for v in (r.prefilter_time_s, r.solver_time_s,
                                                        r.total_time_s))))
            print(rows[-1], flush=True)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", type=Path, default=None)
    ap.add_argument("--exact-cap", type=float, default=30.0, help="seconds (default 30)")
    ap.add_argument("--m3500-90", action="store_true", help="add M3500 at 90 %% outliers")
    args = ap.parse_args(argv)
    cases = [(d, r) for d in ("INTEL-sesync", "M3500") for r in (0.1, 0.5, 0.9)
             if args.m3500_90 or (d, r) != ("M3500", 0.9)]
    t0, load0 = time.perf_counter(), os.getloadavg()[0]
    scale = scaling(args.exact_cap)
    acc = accuracy(cases)
    return finish("pcm_bench.py", argv, t0, load0,
                  f"defaults p_odom = p = {api.PCM_DEFAULT_PAIR_PROB}, clique auto",
                  ["PCM's steps as the loop closures grow (M3500, random outliers):", "",
                   *scale, "", "PCM + GNC-TLS against GNC-TLS and DCS (NumPy engine, seed 0):",
                   "", *acc], args.output)


if __name__ == "__main__":
    sys.exit(main())

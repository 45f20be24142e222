"""What one Python outer loop costs Ceres: GNC-TLS (``restart`` schedule) through
``rbench_ceres --serve``, per instance: the adapter's wall time, its set-up (mapping,
writing the graph, starting the helper, reading it and building the problem), the sum of
the helper's ``ceres::Solve`` times, and the rest -- the round trips (per request: the time
to its reply minus the helper's solve; framing, pipes, the helper's x² and weight updates,
waiting to be scheduled) and the Python loop (weights, tests) -- as a share of the wall
time (target < 5 %).

    .venv/bin/python benchmarks/outer_loop_bench.py \\
        [--old-helper OLD_CHECKOUT/build/ceres/rbench_ceres] [-o benchmarks/outer_loop.md]

(the public datasets from ``RBENCH_DATA_PATH``, as everywhere; ``OLD_CHECKOUT`` a checkout
of rbench commit bba461d or older with its helper built, below)

``--per-request`` adds what one request costs on M3500 at 10 %: 40 evaluations and 40
one-step solves from its least-squares optimum, median time beyond ``ceres::Solve``.

``--old-helper`` names a helper built before the C++ GNC loop was deleted (rbench commit
bba461d or older): the same instance then also runs through its one-shot ``strategy:
"gnc"`` spec, for its wall time (subprocess included), solver time and how many loop
closures the two loops classify differently.  Instances: M3500 at 10 and 50 % and
sphere2500 at 10 % random outliers (seed 1); per instance the run of least wall time of
``--reps`` (the load average is printed: on a busy machine the round trips grow most, as
every request waits for the helper to be scheduled).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from adapters.ceres_backend.adapter import CeresAdapter, base_spec  # noqa: E402
from rbench import api  # noqa: E402

import emit  # noqa: E402  (benchmarks/emit.py)

INSTANCES = (("M3500", 0.1), ("M3500", 0.5), ("sphere2500", 0.1))
METHOD = api.MethodSpec.parse("gnc-tls-restart")


def old_loop(exe: str, graph, method: api.MethodSpec, options: api.SolveOptions) -> dict:
    """The deleted C++ loop: one ``rbench_ceres GRAPH SPEC OUT`` with the spec the adapter
    used to send for GNC (``strategy: "gnc"``)."""
    spec = base_spec(graph, method.robust_mask(graph), options)
    g = api.map_gnc(method.make_kernel(graph.tangent_dim), "ceres")
    spec.update(loss={"name": "trivial", "args": []}, strategy="gnc",
                gnc={"loss": g.loss, "cbar": g.library_threshold, "step": method.gnc_step,
                     "schedule": method.gnc_schedule, "max_outer": method.gnc_max_outer,
                     "inner_iterations": method.gnc_inner_iterations})
    with tempfile.TemporaryDirectory() as tmp:
        gp, sp, op = (Path(tmp) / n for n in ("g.g2o", "s.json", "o.json"))
        t0 = time.perf_counter()
        api.write_graph(graph, gp, "g2o")
        sp.write_text(json.dumps(spec))
        subprocess.run([exe, str(gp), str(sp), str(op)], check=True, capture_output=True)
        out = json.loads(op.read_text())
        out["wall_s"] = time.perf_counter() - t0
    return out


def per_request(reps: int = 40) -> str:
    """Median cost of one evaluation and of one 1-step solve beyond its ``ceres::Solve``."""
    from adapters.ceres_backend import serve

    g = api.inject(api.load_graph("M3500"), api.OutlierSpec(ratio=0.1, seed=1))
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        api.write_graph(g, tmp / "g.g2o", "g2o")
        spec = base_spec(g, g.loop_mask, api.SolveOptions())
        (tmp / "s.json").write_text(json.dumps(spec))
        srv = serve.Server(CeresAdapter().helper, tmp / "g.g2o", tmp / "s.json", g.ids,
                           g.n_edges, 3, None)
        try:
            x = srv.request(serve.SOLVE, g.poses, np.ones(g.n_edges)).poses
            cost = {}
            for label, kind in (("evaluation", serve.EVALUATE), ("1-step solve", serve.SOLVE)):
                t = []
                for _ in range(reps):
                    t0 = time.perf_counter()
                    r = srv.request(kind, x, np.ones(g.n_edges), 1)
                    t.append(time.perf_counter() - t0 - r.solver_s)
                cost[label] = 1e3 * float(np.median(t))
        finally:
            srv.close()
    return "per request on M3500 (median of %d, beyond ceres::Solve): " % reps + ", ".join(
        f"{k} {v:.2f} ms" for k, v in cost.items())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--old-helper", help="a helper with the C++ GNC loop, to compare")
    ap.add_argument("--reps", type=int, default=1)
    ap.add_argument("--per-request", action="store_true", help="also time single requests")
    ap.add_argument("-o", "--output", help="write the table here (default: stdout)")
    args = ap.parse_args(argv)
    ceres = CeresAdapter()
    if not ceres.available().ok:
        print(f"ceres unavailable: {ceres.available().reason}", file=sys.stderr)
        return 1
    opts = api.SolveOptions()
    t0, load0 = time.perf_counter(), os.getloadavg()[0]
    head = ["dataset", "outliers", "outer it.", "requests", "wall (s)", "set-up (s)",
            "solver (s)", "round trips (s)", "Python loop (s)", "share"]
    if args.old_helper:
        head += ["old C++ loop wall (s)", "old solver (s)", "loop closures classified "
                 "differently"]
    rows = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, ratio in INSTANCES:
        g = api.inject(api.load_graph(name), api.OutlierSpec(ratio=ratio, seed=1))
        r = min((ceres.solve(g, METHOD, opts) for _ in range(args.reps)),
                key=lambda r: r.extra["total_time_s"])
        wall, setup, solver = r.extra["total_time_s"], r.extra["setup_s"], r.solver_time_s
        trips = r.extra["round_trip_s"]
        rest = wall - setup - solver
        cells = [name, f"{ratio:.0%}", str(r.extra["gnc_outer_iterations"]),
                 str(r.extra["requests"]), f"{wall:.2f}", f"{setup:.3f}", f"{solver:.2f}",
                 f"{trips:.3f}", f"{rest - trips:.3f}", f"{rest / wall:.1%}"]
        if args.old_helper:
            o = old_loop(args.old_helper, g, METHOD, opts)
            differ = np.count_nonzero((np.asarray(o["weights"])[g.loop_mask] > 0.5)
                                      != (r.weights[g.loop_mask] > 0.5))
            cells += [f"{o['wall_s']:.2f}", f"{o['solver_time_s']:.2f}", str(differ)]
        rows.append("| " + " | ".join(cells) + " |")
        print(rows[-1], file=sys.stderr)
    if args.per_request:
        rows += ["", per_request()]
    return emit.finish("outer_loop_bench.py", argv, t0, load0,
                       f"GNC-TLS restart schedule, random outliers seed 1; fastest of "
                       f"{args.reps} run(s) per instance", rows, args.output)


if __name__ == "__main__":
    sys.exit(main())

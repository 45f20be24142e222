"""rbench benchmarks: NumPy engine vs GTSAM, measured side by side in one run.

    python benchmarks/run.py                        # every section (part of make bench)
    python benchmarks/run.py --only clean,gnc --quick

Each section writes its own ``benchmarks/run_<section>.md`` (the command, date, wall time
and load on its first line, then the table; the ``scaling`` section also
``benchmarks/scaling.png``); ``make bench-docs`` puts them into BENCHMARKS.md.  Measured
rows are kept in ``benchmarks/results.json``, so a ``--only`` run rewrites only its
sections' files.

Sections: ``clean`` (L2 LM/GN on clean M3500 and sphere2500, with the time of one sparse
factorization of the same system as the floor), ``gnc`` (GNC-TLS at 50 % outliers, NumPy vs
GTSAM's GncLMOptimizer: time, ATE, precision, recall), ``ratio`` (time per iteration
against the outlier ratio), ``scaling`` (time and peak memory per LM iteration on synthetic
graphs from 1e3 to 1e6 poses, each size in its own process).  Times are wall-clock seconds,
minimum over repetitions; ratios are NumPy / GTSAM from the same run.  The NumPy GNC-TLS
rows use the ``restart`` schedule (``gnc-tls-restart``) against GTSAM's
``GncLMOptimizer``; the NumPy reproduction of GTSAM's schedule is measured by
benchmarks/gnc_exact_bench.py.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import emit  # noqa: E402

from adapters.numpy_irls.normal_equations import assemble  # noqa: E402
from adapters.numpy_irls.linearize import jacobians  # noqa: E402
from adapters.numpy_irls.solver import Problem  # noqa: E402
from rbench import api  # noqa: E402
from rbench.api import MethodSpec, OutlierSpec, SolveOptions  # noqa: E402

# result columns written by older versions of this script, under the run record's names
RENAMED = {"time_s": "solver_time_s", "ate_m": "ate_trans_m", "ate_deg": "ate_rot_deg"}


class Instance:
    """One corrupted (or clean) instance, built and given its reference once, through
    rbench.api; :meth:`run` returns the run's :class:`~rbench.run.record.RunRecord`."""

    def __init__(self, dataset: str, ratio: float = 0.0, seed: int = 1):
        outl = OutlierSpec(ratio=ratio, seed=seed) if ratio > 0 else None
        self.base = api.RunSpec(dataset=dataset, outliers=outl)
        self.inst = api.build_instance(self.base)
        self.graph = self.inst.graph
        self.ref = api.resolve_reference(self.inst)

    def run(self, adapter: str, method: MethodSpec, options: SolveOptions):
        spec = api.RunSpec(dataset=self.base.dataset, outliers=self.base.outliers,
                           method=method, adapter=adapter, options=options)
        return api.execute(spec, api.get_adapter(adapter), self.inst, self.ref).record


def best_of_pair(fa, fb, reps):
    """Run ``fa`` and ``fb`` alternately ``reps`` times each (so that machine noise hits
    both alike) and keep each one's fastest record."""
    best = [None, None]
    for _ in range(reps):
        for k, f in enumerate((fa, fb)):
            r = f()
            if best[k] is None or r.solver_time_s < best[k].solver_time_s:
                best[k] = r
    return best


def factor_floor(graph) -> float:
    """Seconds of one numeric sparse factorization of the first GN system."""
    prob = Problem.from_graph(graph)
    x2, T, r = prob.evaluate(graph.poses)
    Ji, Jj = jacobians(graph.dim, T, r)
    p = prob.pattern(np.ones(graph.n_edges, bool))
    H, _ = assemble(p, r, Ji, Jj, graph.information)
    prob.linear.factor_only(H)
    return min(prob.linear.factor_only(H) for _ in range(3))


# ------------------------------------------------------------------------------ sections
def clean(datasets, reps):
    rows = []
    for name in datasets:
        inst = Instance(name)
        floor = factor_floor(inst.graph)
        for alg in ("lm", "gn"):
            o = SolveOptions(algorithm=alg)
            ours, ref = best_of_pair(lambda: inst.run("numpy", MethodSpec("l2"), o),
                                     lambda: inst.run("gtsam", MethodSpec("l2"), o), reps)
            rows.append({
                "dataset": name, "algorithm": alg,
                "numpy_s": ours.solver_time_s, "numpy_it": ours.iterations,
                "gtsam_s": ref.solver_time_s, "gtsam_it": ref.iterations,
                "ratio": ours.solver_time_s / ref.solver_time_s,
                "numpy_s_per_it": ours.solver_time_s / ours.iterations,
                "gtsam_s_per_it": ref.solver_time_s / ref.iterations,
                "factor_s": floor,
                "cost_rel_diff": abs(ours.cost - ref.extra["rbench_cost"]) / ref.extra["rbench_cost"],
            })
            print("clean", rows[-1], flush=True)
    return rows


def gnc(datasets, ratio, timeout_s):
    rows = []
    opts = SolveOptions(timeout_s=timeout_s)
    for name in datasets:
        inst = Instance(name, ratio)
        runs = {
            "numpy (restart)": inst.run("numpy", MethodSpec.parse("gnc-tls-restart"), opts),
            "gtsam": inst.run("gtsam", MethodSpec.parse("gnc-tls"), opts),
        }
        for who, r in runs.items():
            rows.append({"dataset": name, "ratio": ratio, "who": who, "status": r.status,
                         "solver_time_s": r.solver_time_s, "iterations": r.iterations,
                         "ate_trans_m": r.ate_trans_m, "ate_rot_deg": r.ate_rot_deg,
                         "precision": r.precision, "recall": r.recall,
                         "reference": r.reference})
            print("gnc", rows[-1], flush=True)
    return rows


def ratio_sweep(datasets, ratios, timeout_s):
    rows = []
    for name in datasets:
        for R in ratios:
            inst = Instance(name, R)
            ours = inst.run("numpy", MethodSpec.parse("gnc-tls-restart"),
                            SolveOptions(timeout_s=timeout_s))
            lm = inst.run("gtsam", MethodSpec("l2"),
                          SolveOptions(max_iterations=2, timeout_s=timeout_s))
            rows.append({"dataset": name, "ratio": R, "numpy_gnc_s_per_it":
                         ours.solver_time_s / max(1, ours.iterations),
                         "numpy_gnc_s": ours.solver_time_s, "numpy_gnc_it": ours.iterations,
                         "numpy_gnc_status": ours.status,
                         "gtsam_lm_s_per_it": lm.solver_time_s / max(1, lm.iterations),
                         "gtsam_lm_it": lm.iterations})
            print("ratio", rows[-1], flush=True)
    return rows


def scaling_one(gen: str, n: int) -> dict:
    """One size, in this process (called through a subprocess for a clean peak RSS)."""
    spec = (f"synthetic:manhattan2d?n={n}&seed=0" if gen == "manhattan2d" else
            f"synthetic:sphere3d?rings={int(round(np.sqrt(n)))}&per_ring={int(round(np.sqrt(n)))}&seed=0")
    inst = Instance(spec)
    g = inst.graph
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    r = inst.run("numpy", MethodSpec("l2"), SolveOptions(max_iterations=3))
    per_it = r.solver_time_s / r.iterations
    floor = factor_floor(g)
    rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {"generator": gen, "poses": g.n_poses, "edges": g.n_edges, "s_per_it": per_it,
            "factor_s": floor, "peak_rss_mb": rss1 / 1024, "rss_before_mb": rss0 / 1024,
            "iterations": r.iterations}


def scaling(sizes, gens):
    rows = []
    for gen in gens:
        for n in sizes[gen]:
            out = subprocess.run([sys.executable, __file__, "--scaling-one", gen, str(n)],
                                 capture_output=True, text=True, timeout=3600)
            if out.returncode != 0:
                rows.append({"generator": gen, "poses": n, "error": out.stderr[-300:]})
            else:
                rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
            print("scaling", rows[-1], flush=True)
    return rows


# ------------------------------------------------------------------------------ report
def plot_scaling(rows, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    for gen in sorted({r["generator"] for r in rows}):
        rr = [r for r in rows if r["generator"] == gen and "error" not in r]
        n = [r["poses"] for r in rr]
        ax[0].loglog(n, [r["s_per_it"] for r in rr], "o-", label=f"{gen}: LM iteration")
        ax[0].loglog(n, [r["factor_s"] for r in rr], "x--", label=f"{gen}: one factorization")
        ax[1].loglog(n, [r["peak_rss_mb"] for r in rr], "o-", label=gen)
    ax[0].set_xlabel("poses")
    ax[0].set_ylabel("seconds")
    ax[0].legend(fontsize=7)
    ax[0].grid(True, which="both", alpha=0.3)
    ax[1].set_xlabel("poses")
    ax[1].set_ylabel("peak RSS (MB)")
    ax[1].legend(fontsize=7)
    ax[1].grid(True, which="both", alpha=0.3)
    fig.suptitle("NumPy engine scaling (synthetic graphs, L2 LM)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def table(rows, cols, fmt):
    head = "| " + " | ".join(cols) + " |\n|" + "|".join("---" for _ in cols) + "|\n"
    body = ""
    for r in rows:
        cells = []
        for c in cols:
            v = r.get(c)
            cells.append("–" if v is None else (fmt.get(c, "{}").format(v)))
        body += "| " + " | ".join(cells) + " |\n"
    return head + body


#: per section: its file under benchmarks/, its columns, their formats, what holds for every row
SECTIONS = {
    "clean": ("run_clean.md",
              ["dataset", "algorithm", "numpy_s", "numpy_it", "gtsam_s", "gtsam_it", "ratio",
               "numpy_s_per_it", "gtsam_s_per_it", "factor_s", "cost_rel_diff"],
              {"numpy_s": "{:.3f}", "gtsam_s": "{:.3f}", "ratio": "{:.2f}",
               "numpy_s_per_it": "{:.4f}", "gtsam_s_per_it": "{:.4f}", "factor_s": "{:.4f}",
               "cost_rel_diff": "{:.1e}"},
              "clean L2, NumPy and GTSAM alternating, minimum of the repetitions"),
    "gnc": ("run_gnc.md",
            ["dataset", "who", "status", "solver_time_s", "iterations", "ate_trans_m",
             "ate_rot_deg", "precision", "recall"],
            {"solver_time_s": "{:.2f}", "ate_trans_m": "{:.4f}", "ate_rot_deg": "{:.3f}",
             "precision": "{:.3f}", "recall": "{:.3f}"},
            "50 % random outliers, seed 1, χ²(0.99), odometry known inliers, one run each"),
    "ratio": ("run_ratio.md",
              ["dataset", "ratio", "numpy_gnc_s_per_it", "numpy_gnc_s", "numpy_gnc_it",
               "numpy_gnc_status", "gtsam_lm_s_per_it", "gtsam_lm_it", "gtsam_over_numpy"],
              {"numpy_gnc_s_per_it": "{:.4f}", "numpy_gnc_s": "{:.2f}",
               "gtsam_lm_s_per_it": "{:.4f}", "gtsam_over_numpy": "{:.2g}"},
              "random outliers, seed 1; NumPy GNC-TLS restart schedule, GTSAM L2 LM "
              "2 iterations"),
    "scaling": ("run_scaling.md",
                ["generator", "poses", "edges", "s_per_it", "factor_s", "peak_rss_mb", "error"],
                {"s_per_it": "{:.4f}", "factor_s": "{:.4f}", "peak_rss_mb": "{:.0f}"},
                "synthetic graphs, L2 LM, 3 iterations, each size in its own process"),
}


def section_text(name: str, rows, head: str) -> str:
    """Section ``name``'s file: the ``head`` line (:func:`emit.header`), then its table."""
    _, cols, fmt, _ = SECTIONS[name]
    if name == "ratio":
        rows = [dict(r, gtsam_over_numpy=r["gtsam_lm_s_per_it"] / r["numpy_gnc_s_per_it"])
                for r in rows]
    return head + "\n\n" + table(rows, cols, fmt)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--only", default="clean,gnc,ratio,scaling")
    ap.add_argument("--quick", action="store_true", help="fewer repetitions and sizes")
    ap.add_argument("--out-dir", default=str(ROOT / "benchmarks"),
                    help="where each section's run_<section>.md goes")
    ap.add_argument("--json", default=str(ROOT / "benchmarks" / "results.json"))
    ap.add_argument("--timeout", type=float, default=300.0)
    ap.add_argument("--scaling-one", nargs=2, metavar=("GEN", "N"))
    ap.add_argument("--datasets", default="M3500,sphere2500",
                    help="datasets of the ratio section")
    ap.add_argument("--ratios", default="0,0.1,0.5,0.8",
                    help="outlier ratios of the ratio section; rows of other ratios already "
                         "in results.json are kept")
    a = ap.parse_args()
    if a.scaling_one:
        print(json.dumps(scaling_one(a.scaling_one[0], int(a.scaling_one[1]))))
        return
    only = set(a.only.split(","))
    reps = 1 if a.quick else 3
    res_path = Path(a.json)
    results = json.loads(res_path.read_text()) if res_path.exists() else {}
    results = {sec: [{RENAMED.get(k, k): v for k, v in row.items()} for row in rows]
               for sec, rows in results.items()}
    for name in [n for n in SECTIONS if n in only]:
        t0, load0 = time.perf_counter(), os.getloadavg()[0]
        if name == "clean":
            results["clean"] = clean(["M3500", "sphere2500"], reps)
        elif name == "gnc":
            results["gnc"] = gnc(["M3500", "sphere2500"], 0.5, a.timeout)
        elif name == "ratio":
            ratios = [float(v) for v in a.ratios.split(",")]
            names = a.datasets.split(",")
            new = ratio_sweep(names, ratios, a.timeout)
            keep = [r for r in results.get("ratio", [])
                    if r["ratio"] not in ratios or r["dataset"] not in names]
            results["ratio"] = sorted(keep + new, key=lambda r: (r["dataset"], r["ratio"]))
        else:
            sizes = {"manhattan2d": [1000, 10000, 100000] + ([] if a.quick else [1000000]),
                     "sphere3d": [1024, 10000, 99856]}
            results["scaling"] = scaling(sizes, ["manhattan2d", "sphere3d"])
            plot_scaling(results["scaling"], ROOT / "benchmarks" / "scaling.png")
        res_path.write_text(json.dumps(results, indent=1))
        head = emit.header("run.py", None, t0, load0, SECTIONS[name][3])
        out = Path(a.out_dir) / SECTIONS[name][0]
        emit.write(out, section_text(name, results[name], head))
        print(f"wrote {out}")


if __name__ == "__main__":
    main()

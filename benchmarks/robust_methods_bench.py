"""Switchable constraints and max-mixture against DCS, GNC-TLS and Huber on Vertigo's
corrupted files, and how the NumPy engine solves SC's linear systems.

    nice -n 19 python benchmarks/robust_methods_bench.py -o benchmarks/robust_methods.md

Part 1 (``schur``): one Gauss-Newton system of switchable constraints at the file's initial
poses, solved (a) as the engine does, the switch block eliminated by its Schur complement
(same sparsity as the pose graph), and (b) by CHOLMOD on the larger system with the
switches appended; both steps are checked to agree.  Part 2 (``vertigo``): every method on
every Vertigo file with its labels, from the file's poses, NumPy engine (and Ceres for SC /
MM): ATE against the dataset's reference, precision / recall, solver time.  Part 3
(``injected``, issue 13's benchmark): M3500, INTEL-sesync and sphere2500 with rbench's
injected outliers (random at 10 / 50 / 90 %, groups of 10 at 50 %; seed 0), SC, MM,
PCM + GNC-TLS, GNC-TLS, DCS and Huber on the NumPy engine, from the dataset's start, each
with a per-run time limit (``--timeout``, default 120 s); a method that timed out at a
ratio is not run at the higher ratios of that model, and PCM is not run where its
pairwise step alone (O(loop closures²), BENCHMARKS.md "PCM") would exceed the limit.
Part 4 (``gtsam``, not in the default parts): GTSAM's switchable constraints (a Python
``CustomFactor`` per switchable edge) against its plain L2, time per LM iteration;
part 5 (``callback``, not in the default parts either): the cost of one callback as the
Values grow.
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import os
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from rbench import api
from rbench.api import MethodSpec, OutlierSpec, SolveOptions

import emit  # benchmarks/emit.py (this script's folder)

FILES = ["manhattan_switchable_100", "manhattan_switchable_group10_500",
         "ring_switchable_local_100", "intel_maxmix_100", "sphere2500_switchable_100"]
METHODS = ["sc", "max-mixture", "dcs", "gnc-tls", "huber"]


def _vertigo_dir() -> Path:
    for d in api.data_path_dirs():
        if (d / "vertigo").is_dir():
            return d / "vertigo"
    raise SystemExit("no vertigo/ folder in RBENCH_DATA_PATH")


def _best(f, n=5):
    out = []
    for _ in range(n):
        t = time.perf_counter()
        v = f()
        out.append(time.perf_counter() - t)
    return min(out), v


def schur_vs_full(g) -> dict:
    """Times (s, best of 5) of one SC Gauss-Newton step both ways."""
    from adapters.numpy_irls.normal_equations import assemble
    from adapters.numpy_irls.solver import Problem
    from adapters.numpy_irls.switchable import Switches

    prob = Problem.from_graph(g)
    sw = Switches(api.switch_parameters(MethodSpec.parse("sc"), g), g.edge_i, g.edge_j)
    S = sw.initial
    X = g.poses
    x2, T, r = prob.evaluate(X)
    Ji, Jj = prob.jacobians(T, r)
    _, w = sw.weigh(x2, S)
    p = prob.pattern(w > 0)
    a = p.edges
    d, N = prob.d, p.n_free * prob.d

    def reduced_system():
        H, grad = assemble(p, r[a], Ji[a], Jj[a], w[a, None, None] * prob.information[a])
        lin = sw.linearize(p, r, x2, S, Ji, Jj, prob.information)
        H.data -= lin.data1
        return H, lin.g1 - grad, lin

    def full_system():
        H, grad = assemble(p, r[a], Ji[a], Jj[a], w[a, None, None] * prob.information[a])
        lin = sw.linearize(p, r, x2, S, Ji, Jj, prob.information)
        e = sw.params.edges
        k = e.size
        b = []                                   # H_xs columns: c Jᵀ u at both ends
        for J, end in ((Ji, g.edge_i), (Jj, g.edge_j)):
            v = prob.var[end[e]]
            vals = lin.c[:, None] * np.einsum("kba,kb->ka", J[e], lin.u)
            ok = v >= 0
            rows = (v[ok, None] * d + np.arange(d)).ravel()
            cols = np.repeat(N + np.flatnonzero(ok), d)
            b.append((vals[ok].ravel(), rows, cols))
        vals = np.concatenate([x[0] for x in b])
        rows = np.concatenate([x[1] for x in b])
        cols = np.concatenate([x[2] for x in b])
        Hxs = sp.coo_matrix((vals, (rows, cols)), shape=(N + k, N + k))
        Hss = sp.coo_matrix((lin.h, (N + np.arange(k), N + np.arange(k))), shape=(N + k, N + k))
        Hxx = sp.block_diag([sp.csc_matrix((H.data, H.indices, H.indptr), shape=(N, N)),
                             sp.csc_matrix((k, k))], format="csc")
        Hf = (Hxx + Hxs + Hxs.T + Hss).tocsc()
        Hf.sort_indices()
        return Hf, -np.concatenate([grad, lin.gs]), lin

    red_solver, full_solver = api.SPDSolver("cholmod"), api.SPDSolver("cholmod")
    Hr, br, lin = reduced_system()
    Hf, bf, _ = full_system()
    red_solver.solve(Hr, br)
    full_solver.solve(Hf, bf)                   # analyse once, outside the timing
    t_red_build, _ = _best(reduced_system)
    t_full_build, _ = _best(full_system)
    t_red, dx = _best(lambda: red_solver.solve(Hr, br))
    t_full, xf = _best(lambda: full_solver.solve(Hf, bf))
    delta = np.zeros((g.n_poses, d))
    delta[prob.var >= 0] = dx.reshape(-1, d)
    t_back, ds = _best(lambda: sw.back_substitute(lin, delta, Ji, Jj, 1.0))
    agree = max(float(np.abs(xf[:N] - dx).max()), float(np.abs(xf[N:] - ds).max()))
    return {"n": N, "switches": int(sw.params.edges.size), "nnz_reduced": int(Hr.nnz),
            "nnz_full": int(Hf.nnz), "build_reduced": t_red_build, "build_full": t_full_build,
            "solve_reduced": t_red + t_back, "solve_full": t_full, "max_step_diff": agree}


def run_methods(path: Path, adapters) -> list[dict]:
    rows = []
    labels = str(path.with_suffix(".outliers.txt"))
    for name in METHODS:
        for ad in adapters:
            m = MethodSpec.parse(name)
            spec = api.RunSpec(dataset=str(path), method=m, adapter=ad, labels=labels,
                               options=SolveOptions(max_iterations=200, timeout_s=300))
            try:
                rec = api.run(spec).record
            except Exception as exc:             # unsupported pair: a hole in the table
                rows.append({"file": path.stem, "method": name, "adapter": ad,
                             "status": f"n/a ({str(exc)[:40]})"})
                continue
            rows.append({"file": path.stem, "method": name, "adapter": ad,
                         "status": rec.status, "iterations": rec.iterations,
                         "ate": rec.ate_trans_m, "precision": rec.precision,
                         "recall": rec.recall, "time": rec.solver_time_s,
                         "reference": rec.reference})
    return rows


INJECTED_DATASETS = ["M3500", "INTEL-sesync", "sphere2500"]
#: (model, ratio): random outliers at three ratios, perceptual-aliasing groups of 10
INJECTED_CASES = [("random", 0.1), ("random", 0.5), ("random", 0.9), ("group", 0.5)]
#: method label -> (how it is built, the parameter it runs with, said in the table)
INJECTED_METHODS = {
    # SC's default Ξ = 1 (k = 1 σ) suits Vertigo's weak information, not these graphs'
    "sc": (lambda: MethodSpec.parse("sc", probability=0.99), "Ξ = 1/χ²_d(0.99)"),
    "max-mixture": (lambda: MethodSpec.parse("max-mixture"), "w = 1e-11"),
    "pcm+gnc-tls": (lambda: MethodSpec.parse("pcm+gnc-tls"), "p = 1−1e-6; c̄² = χ²_d(0.99)"),
    "gnc-tls": (lambda: MethodSpec.parse("gnc-tls"), "c̄² = χ²_d(0.99)"),
    "dcs": (lambda: MethodSpec.parse("dcs"), "Φ = 1"),
    "huber": (lambda: MethodSpec.parse("huber"), "k = 1.345"),
}
#: PCM's pairwise test per loop-closure pair (s), measured in BENCHMARKS.md "PCM" (2D: 70 s
#: for 3.9e7 pairs); 3D taken as twice that
PCM_PAIR_S = {2: 1.8e-6, 3: 3.6e-6}


def _pcm_estimate(n_loops: int, dim: int) -> float:
    return 0.5 * n_loops * n_loops * PCM_PAIR_S[dim]


def injected(timeout: float, datasets=INJECTED_DATASETS, cases=INJECTED_CASES) -> list[str]:
    """Part 3's table rows (see the module doc)."""
    rows = ["| dataset | outliers | method | parameter | status | iterations | ATE (m) | "
            "precision | recall | solver time (s) | total (s) |",
            "|---|---|---|---|---|---|---|---|---|---|---|"]
    for ds in datasets:
        base = api.load_graph(ds)
        timed_out: set[tuple[str, str]] = set()
        for model, ratio in cases:
            n_out = int(math.floor(ratio * base.n_loops / (1 - ratio) + 0.5))
            n_loops = base.n_loops + n_out
            case = f"{ratio:.0%} {model}"
            for label, (make, param) in INJECTED_METHODS.items():
                head = f"| {ds} | {case} | {label} | {param} |"
                if (model, label) in timed_out:
                    rows.append(f"{head} skipped (timeout at a lower ratio) | – | – | – | – "
                                "| – | – |")
                    print(rows[-1], flush=True)
                    continue
                if label.startswith("pcm+") and _pcm_estimate(n_loops, base.dim) > timeout:
                    rows.append(f"{head} skipped (PCM pairs ≈ "
                                f"{_pcm_estimate(n_loops, base.dim):.0f} s) | – | – | – | – "
                                "| – | – |")
                    print(rows[-1], flush=True)
                    continue
                spec = api.RunSpec(dataset=ds, outliers=OutlierSpec(
                    ratio=ratio, seed=0, model=model, group_size=10), method=make(),
                    adapter="numpy", options=SolveOptions(max_iterations=200,
                                                          timeout_s=timeout))
                r = api.run(spec).record
                if r.status == "timeout":
                    timed_out.add((model, label))
                rows.append(f"{head} {r.status} | {r.iterations} | {_fmt(r.ate_trans_m, '.3f')} | "
                            f"{_fmt(r.precision, '.3f')} | {_fmt(r.recall, '.3f')} | "
                            f"{_fmt(r.solver_time_s, '.2f')} | {_fmt(r.total_time_s, '.2f')} |")
                print(rows[-1], flush=True)
    return rows


def gtsam_sc_cost() -> list[str]:
    """Part 4 (``gtsam``): GTSAM's SC (one ``CustomFactor`` per switchable edge) against
    the GTSAM adapter's plain L2 on the same file, time per LM iteration."""
    rows = ["| file | switches | variables | L2: iterations, s / iteration | SC: iterations, "
            "s / iteration | ratio |", "|---|---|---|---|---|---|"]
    vdir = _vertigo_dir()
    for f in ("manhattan_switchable_100", "sphere2500_switchable_100"):
        g = api.load_graph(str(vdir / f"{f}.g2o"))
        per = []
        for name, cap in (("l2", 5), ("sc", 2)):
            r = api.get_adapter("gtsam").solve(g, MethodSpec.parse(name),
                                               SolveOptions(max_iterations=cap))
            per.append((r.iterations, r.solver_time_s / max(r.iterations, 1)))
        rows.append(f"| {f} | {g.n_loops} | {g.n_poses + g.n_loops} | {per[0][0]}, "
                    f"{per[0][1]:.3f} | {per[1][0]}, {per[1][1]:.2f} | "
                    f"{per[1][1] / per[0][1]:.0f}× |")
        print(rows[-1], flush=True)
    return rows


def gtsam_callback_cost() -> list[str]:
    """Part 5 (``callback``): what one Python ``CustomFactor`` callback costs when GTSAM's
    optimizer calls it, as the Values grow: the graph of n prior-held Pose2 values with and
    without 200 trivial CustomFactors, the difference divided by the callbacks made."""
    import gtsam

    rows = ["| n values | per callback from GaussNewtonOptimizer.iterate() (µs) | per callback "
            "from Python's fg.error(values) (µs) |", "|---|---|---|"]
    calls = [0]

    def err(this, values, H):
        calls[0] += 1
        if H is not None:
            H[0] = np.zeros((1, 3))
        return np.zeros(1)

    def timed(n: int, custom: int) -> tuple[float, float, int]:
        values, fg = gtsam.Values(), gtsam.NonlinearFactorGraph()
        for k in range(n):
            values.insert(k, gtsam.Pose2(k, 0, 0))
            fg.add(gtsam.PriorFactorPose2(k, gtsam.Pose2(k, 0, 0),
                                          gtsam.noiseModel.Unit.Create(3)))
        for _ in range(custom):
            fg.add(gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(1), [0], err))
        p = gtsam.GaussNewtonParams()
        p.setMaxIterations(1)
        opt = gtsam.GaussNewtonOptimizer(fg, values, p)
        calls[0] = 0
        t = time.perf_counter()
        opt.iterate()
        t_opt, n_opt = time.perf_counter() - t, calls[0]
        calls[0] = 0
        t = time.perf_counter()
        fg.error(values)
        return t_opt, time.perf_counter() - t, n_opt

    for n in (10, 1000, 5000):
        base_opt, base_py, _ = min(timed(n, 0) for _ in range(3))
        with_opt, with_py, n_opt = min(timed(n, 200) for _ in range(3))
        rows.append(f"| {n} | {1e6 * (with_opt - base_opt) / n_opt:.1f} | "
                    f"{1e6 * (with_py - base_py) / 200:.1f} |")
        print(rows[-1], flush=True)
    return rows


def _gtsam_version() -> str:
    from importlib import metadata

    return metadata.version("gtsam")


def _fmt(v, spec):
    return "–" if v is None else format(v, spec)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("-o", "--output", default="benchmarks/robust_methods.md")
    ap.add_argument("--parts", default="schur,vertigo,injected")
    ap.add_argument("--timeout", type=float, default=120.0,
                    help="per-run solver time limit of part 3 (s, default 120)")
    ap.add_argument("--datasets", default=",".join(INJECTED_DATASETS),
                    help="part 3's datasets (default %(default)s)")
    ap.add_argument("--cases", default=",".join(f"{m}:{r}" for m, r in INJECTED_CASES),
                    help="part 3's outlier cases, model:ratio (default %(default)s)")
    args = ap.parse_args()
    t_start, load0 = time.perf_counter(), os.getloadavg()[0]
    vdir = _vertigo_dir()
    out = ["# Switchable constraints and max-mixture", "",
           f"`nice -n 19 python benchmarks/robust_methods_bench.py -o {args.output}` "
           f"({os.cpu_count()} cores, {time.strftime('%Y-%m-%d')})", ""]
    if "schur" in args.parts:
        out += ["## One SC Gauss-Newton system: Schur complement vs CHOLMOD on the full system",
                "", "Times in ms, best of 5; analysis (ordering) done once, not timed; "
                "'solve' = numeric factorization + solve (+ back-substitution for Schur).", "",
                "| file | pose vars | switches | nnz reduced / full | build reduced / full | "
                "solve reduced / full | max step difference |", "|---|---|---|---|---|---|---|"]
        for f in ("manhattan_switchable_100", "sphere2500_switchable_100"):
            g = api.load_graph(str(vdir / f"{f}.g2o"))
            s = schur_vs_full(g)
            out.append(f"| {f} | {s['n']} | {s['switches']} | {s['nnz_reduced']} / "
                       f"{s['nnz_full']} | {1e3 * s['build_reduced']:.1f} / "
                       f"{1e3 * s['build_full']:.1f} | {1e3 * s['solve_reduced']:.1f} / "
                       f"{1e3 * s['solve_full']:.1f} | {s['max_step_diff']:.1e} |")
            print(out[-1], flush=True)
        out.append("")
    if "vertigo" in args.parts:
        out += ["## Vertigo's files (their own Ξ = 1, w = 1e-11; labels `.outliers.txt`)", "",
                "From the file's poses; ATE (m) against the dataset's reference; every "
                "method at its default parameters; time = solver time (s).", "",
                "| file | method | adapter | status | iterations | ATE (m) | precision | "
                "recall | time (s) |", "|---|---|---|---|---|---|---|---|---|"]
        for f in FILES:
            for row in run_methods(vdir / f"{f}.g2o", ["numpy", "ceres"]):
                if row["adapter"] == "ceres" and row["method"] not in ("sc", "max-mixture"):
                    continue
                out.append(f"| {row['file']} | {row['method']} | {row['adapter']} | "
                           f"{row['status']} | {row.get('iterations', '–')} | "
                           f"{_fmt(row.get('ate'), '.3f')} | "
                           f"{_fmt(row.get('precision'), '.3f')} | "
                           f"{_fmt(row.get('recall'), '.3f')} | "
                           f"{_fmt(row.get('time'), '.2f')} |")
                print(out[-1], flush=True)
        out.append("")
    if "injected" in args.parts:
        t_part, load_part = time.perf_counter(), os.getloadavg()[0]
        cases = [(c.split(":")[0], float(c.split(":")[1])) for c in args.cases.split(",")]
        rows = injected(args.timeout, args.datasets.split(","), cases)
        out += ["## Injected outliers: M3500, INTEL-sesync, sphere2500 (NumPy engine)", "",
                f"rbench's injector, seed 0 (random; groups of 10); from the dataset's start; "
                f"max 200 iterations, time limit {args.timeout:.0f} s per run; ATE (m) against "
                "the ground truth (INTEL-sesync: its clean L2 optimum); total = the whole run "
                f"(PCM included).  This part: {time.perf_counter() - t_part:.0f} s, 1-minute "
                f"load average {load_part:.1f} at its start, {os.getloadavg()[0]:.1f} at its "
                "end.", "", *rows, ""]
    if "gtsam" in args.parts:
        t_part, load_part = time.perf_counter(), os.getloadavg()[0]
        rows = gtsam_sc_cost()
        out += ["## Switchable constraints in GTSAM: cost of the Python CustomFactor", "",
                f"GTSAM {_gtsam_version()} LM from the file's poses (capped: L2 5, SC 2 "
                f"iterations); solver time per iteration.  This part: "
                f"{time.perf_counter() - t_part:.0f} s, 1-minute load average "
                f"{load_part:.1f} at its start, {os.getloadavg()[0]:.1f} at its end.", "",
                *rows, ""]
    if "callback" in args.parts:
        rows = gtsam_callback_cost()
        out += ["## One Python CustomFactor callback against the size of the Values", "",
                "200 trivial CustomFactors on one pose beside n prior-held Pose2 values; time "
                "with them minus time without, per callback, best of 3.", "", *rows, ""]
    out.insert(3, f"Whole run {time.perf_counter() - t_start:.0f} s; 1-minute load average "
                  f"{load0:.1f} at the start, {os.getloadavg()[0]:.1f} at the end.")
    emit.write(args.output, "\n".join(out) + "\n")


if __name__ == "__main__":
    main()

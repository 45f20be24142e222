"""Switchable constraints and max-mixture against DCS, GNC-TLS and Huber on Vertigo's
corrupted files, and how the NumPy engine solves SC's linear systems.

    nice -n 19 python benchmarks/robust_methods_bench.py -o benchmarks/robust_methods.md

Part 1 (``schur``): one Gauss-Newton system of switchable constraints at the file's initial
poses, solved (a) as the engine does, the switch block eliminated by its Schur complement
(same sparsity as the pose graph), and (b) by CHOLMOD on the larger system with the
switches appended; both steps are checked to agree.  Part 2 (``vertigo``): every method on
every Vertigo file with its labels, from the file's poses, NumPy engine (and Ceres for SC /
MM): ATE against the dataset's reference, precision / recall, solver time.
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from rbench import api, instance, registry, switchable
from rbench.adapter import SolveOptions
from rbench.methods import MethodSpec

FILES = ["manhattan_switchable_100", "manhattan_switchable_group10_500",
         "ring_switchable_local_100", "intel_maxmix_100", "sphere2500_switchable_100"]
METHODS = ["sc", "max-mixture", "dcs", "gnc-tls", "huber"]


def _vertigo_dir() -> Path:
    for d in registry.data_path_dirs():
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
    from adapters.numpy_irls.linsolve import SPDSolver
    from adapters.numpy_irls.normal_equations import assemble
    from adapters.numpy_irls.solver import Problem
    from adapters.numpy_irls.switchable import Switches

    prob = Problem.from_graph(g)
    sw = Switches(switchable.switch_parameters(MethodSpec.parse("sc"), g), g.edge_i, g.edge_j)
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

    red_solver, full_solver = SPDSolver("cholmod"), SPDSolver("cholmod")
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


def _fmt(v, spec):
    return "–" if v is None else format(v, spec)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("-o", "--output", default="benchmarks/robust_methods.md")
    ap.add_argument("--parts", default="schur,vertigo")
    args = ap.parse_args()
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
            g = registry.load_dataset(str(vdir / f"{f}.g2o"))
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
    Path(args.output).write_text("\n".join(out) + "\n")


if __name__ == "__main__":
    main()

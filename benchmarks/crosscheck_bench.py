"""Cross-library agreement at scale (issue 22's "Done when"): ``rbench crosscheck`` with its
defaults (tight solves, GNC on its reference schedule everywhere) on each dataset x
outlier ratio, one table per instance, and one line per instance saying whether every
method that more than one adapter runs gives the same answer on every adapter.

Each library is compared with the NumPy engine run in that library's residual convention
(:mod:`rbench.graph.crosscheck`): ``dpose_m`` the largest pose difference, ``ate_between_m``
the aligned RMSE between the two, ``cost_rel`` the relative cost difference,
``inliers_differ`` loop closures classified differently at weight 0.5, ``flag`` why the two
disagree (``cost``: different minima; ``inliers``: same cost, other classification;
``unfinished``: not both converged; ``first-solve``: GNC's reference loop whose first,
least-squares solve already ended apart, ``first_rel`` -- each library's own LM stopping
elsewhere on that ill-posed problem, the inner solver and not the mapping).  The
``tp``/``fp`` columns (true / false positive loop closures against the injected labels)
also compare runs across residual conventions: two rows of one method with different
counts kept different inlier sets.

Usage: ``python benchmarks/crosscheck_bench.py [-o benchmarks/crosscheck_DATASET.md]
[--datasets M3500 sphere2500] [--ratios 0.1 0.5] [--methods dcs ...] [--only]
[--seed 0] [--timeout S]``.  ``--methods`` adds to the crosscheck's defaults (``--only``:
runs just those).  Every run has the per-run timeout (a timed-out run is a row with status
``timeout``, listed in the summary, never a gap).  A timeout is not quite free: with a
deadline g2o runs ``optimize()`` in chunks and its LM re-initialises its damping at each
(:func:`adapters.g2o_backend.graph.optimize`), so g2o's rows can differ slightly from an
untimed ``rbench crosscheck``; ``--timeout 0`` runs without one, exactly as the CLI does.
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path

from emit import finish
from rbench import api

DEFAULT_METHODS = ("l2", "huber", "cauchy", "gnc-tls")
DATASETS = ("M3500", "sphere2500")
RATIOS = (0.1, 0.5)
#: statuses of a run that has an answer to compare
OK = tuple(api.OK_STATUSES)
#: statuses of a run that did not run at all (the adapter cannot or is not installed)
SKIPPED = ("unsupported", "unavailable")
#: (column, format) of each instance table
COLUMNS = (("method", "{}"), ("adapter", "{}"), ("status", "{}"), ("iterations", "{}"),
           ("gnc_outer", "{}"), ("solver_time_s", "{:.2f}"), ("dpose_m", "{:.2e}"), ("ate_between_m", "{:.1e}"),
           ("cost_rel", "{:+.1e}"), ("first_rel", "{:+.1e}"), ("inliers_differ", "{}"),
           ("flag", "{}"), ("tp", "{}"),
           ("fp", "{}"))


def facts(row) -> dict:
    """The table's values of one :class:`rbench.api.CrosscheckRow` as a plain dict (the
    NumPy baselines' adapter named with their residual convention)."""
    rec = row.record
    adapter = f"numpy ({row.residual})" if row.baseline is None and rec.adapter == "numpy" \
        else rec.adapter
    outer = rec.extra.get("gnc_outer_iterations")
    if outer is None and "runs" in rec.extra:       # GTSAM's GncLMOptimizer: LM runs - 1
        outer = max(len(rec.extra["runs"]) - 1, 0)
    return {"method": rec.method, "adapter": adapter, "residual": row.residual,
            "status": rec.status, "iterations": rec.iterations, "gnc_outer": outer,
            "solver_time_s": rec.solver_time_s,
            "dpose_m": row.dpose_m, "ate_between_m": row.ate_between_m,
            "cost_rel": row.cost_rel, "first_rel": row.first_cost_rel,
            "inliers_differ": row.inliers_differ, "flag": row.flag,
            "tp": rec.tp, "fp": rec.fp, "baseline": row.baseline, "message": rec.message}


def table(rows: list[dict]) -> list[str]:
    """Markdown lines of one instance's rows (``-`` for a missing value)."""
    head = "| " + " | ".join(c for c, _ in COLUMNS) + " |"
    out = [head, "|" + "---|" * len(COLUMNS)]
    for r in rows:
        cells = ["-" if r[c] is None else fmt.format(r[c]) for c, fmt in COLUMNS]
        if r["flag"]:
            cells[COLUMNS.index(("flag", "{}"))] = f"**{r['flag']}**"
        out.append("| " + " | ".join(cells) + " |")
    return out


def summary(rows: list[dict]) -> str:
    """One line: "all agree" when every method run by more than one adapter has no flagged
    row, no run without an answer, and one tp/fp count within each residual convention;
    otherwise each method's disagreements (which adapter against which baseline, how).
    Different counts *between* conventions (log: NumPy, GTSAM, ...; g2o: g2o, ...) are
    noted apart: those are two objectives, not two solvers of one."""
    notes = []
    for method in dict.fromkeys(r["method"] for r in rows):
        mine = [r for r in rows if r["method"] == method]
        ran = [r for r in mine if r["status"] in OK and r["tp"] is not None]
        if len([r for r in mine if r["status"] not in SKIPPED]) < 2:
            continue
        for r in mine:
            if r["status"] not in OK + SKIPPED:
                notes.append(f"{method} @ {r['adapter']}: {r['status']}")
            elif r["status"] in OK and r["flag"]:
                notes.append(f"{method} @ {r['adapter']} vs {r['baseline']}: {r['flag']} "
                             f"(cost_rel {r['cost_rel']:+.1e}, {r['inliers_differ']} inliers "
                             f"differ, dpose {r['dpose_m']:.2g} m)")
        by_conv = {c: {(r["tp"], r["fp"]) for r in ran if r["residual"] == c}
                   for c in dict.fromkeys(r["residual"] for r in ran)}
        if any(len(v) > 1 for v in by_conv.values()):
            notes.append(f"{method}: tp/fp differ across adapters ("
                         + ", ".join(f"{r['adapter']} {r['tp']}/{r['fp']}" for r in ran) + ")")
        elif len(set().union(*by_conv.values())) > 1:
            notes.append(f"{method}: tp/fp differ between residual conventions ("
                         + ", ".join(f"{c} {tp}/{fp}" for c, v in by_conv.items()
                                     for tp, fp in v) + ")")
    return "all agree" if not notes else "; ".join(notes)


def run_instance(dataset: str, ratio: float, seed: int, methods, timeout_s: float):
    """The crosscheck rows (as :func:`facts`) of one instance, every available adapter, the
    crosscheck's own options plus the per-run timeout, one method at a time (each with its
    own baselines, as in one call; the progress goes to stderr); and the wall time."""
    t0 = time.perf_counter()
    opts = dataclasses.replace(api.CROSSCHECK_OPTIONS, timeout_s=timeout_s or None)
    outliers = api.outlier_spec("random", ratio=ratio, seed=seed)
    rows = []
    for m in methods:
        t1 = time.perf_counter()
        new = [facts(r) for r in api.crosscheck(dataset, outliers, [m], options=opts)]
        rows += new
        print(f"  {dataset} R={ratio:g} {m}: {time.perf_counter() - t1:.0f} s", *table(new)[2:],
              sep="\n", file=sys.stderr, flush=True)
    return rows, time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", type=Path, default=None)
    ap.add_argument("--datasets", nargs="+", default=list(DATASETS))
    ap.add_argument("--ratios", nargs="+", type=float, default=list(RATIOS))
    ap.add_argument("--methods", nargs="+", default=[],
                    help="methods added to the defaults " + ",".join(DEFAULT_METHODS))
    ap.add_argument("--only", action="store_true", help="run only --methods")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--timeout", type=float, default=600.0, help="per-run timeout (s; 0: none)")
    args = ap.parse_args(argv)
    methods = list(args.methods) if args.only else \
        list(dict.fromkeys([*DEFAULT_METHODS, *args.methods]))
    t0, load0 = time.perf_counter(), os.getloadavg()[0]
    body, lines = [], []
    for ds in args.datasets:
        for ratio in args.ratios:
            rows, wall = run_instance(ds, ratio, args.seed, methods, args.timeout)
            line = summary(rows)
            lines.append(f"* {ds} R={ratio:g}: {line}")
            body += [f"### {ds}, {ratio:g} random outliers (seed {args.seed}; {wall:.0f} s)",
                     "", *table(rows), "", f"Summary: {line}", ""]
            print(lines[-1], file=sys.stderr, flush=True)
    body += ["### Summary", "", *lines]
    return finish("crosscheck_bench.py", argv, t0, load0,
                  f"api.crosscheck defaults (rel_cost_tol 1e-12, max 500 iterations), every "
                  + (f"available adapter, per-run timeout {args.timeout:g} s" if args.timeout
                     else "available adapter, no timeout"), body, args.output)


if __name__ == "__main__":
    sys.exit(main())

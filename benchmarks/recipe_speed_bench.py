"""The robust-start recipe end to end against GTSAM's DCS used natively (issue 25's third
goal): the recipe should take at most 2x DCS's time wherever DCS reaches the clean optimum,
and be no slower than its GTSAM GNC reference anywhere.

On the same corrupted instance, side by side in one run:

* **recipe**: ``gnc-tls-fast-gate`` from ``robust-chordal`` (``--init robust-chordal
  --gnc-mu0 gate --gnc-schedule fast``), NumPy engine, through ``api.run``; its time is the
  initial guess plus the solve (what a user waits for once the file is read).
* **robust-start**: the guarded preset around the recipe (the dcs fallback and, in doubt, the
  second opinion are part of its solve time; BENCHMARKS.md "Guarded robust start").
* **GTSAM DCS natively**: the instance written as a plain g2o file, ``gtsam.readG2o``, each
  loop closure's noise model wrapped in ``Robust(DCS)`` with rbench's ``dcs`` mapped onto
  GTSAM (``api.map_kernel``: GTSAM's own default, c = 1), the prior of GTSAM's g2o examples,
  LM from the file's start (``benchmarks/fairness.py``); time of ``optimize()``.
* **GTSAM GNC**: ``gnc-tls`` on the GTSAM adapter (``GncLMOptimizer``, the reference schedule,
  from the file's start; the adapter is GTSAM used natively, BENCHMARKS.md "Fairness"),
  one run under ``--gnc-timeout`` (it takes minutes on M3500 at 50 %): a timeout is a lower
  bound on its time, so a method faster than it is faster than GNC, and one slower than it
  is ``slower`` against that bound only (GNC's own time is then unknown).

ATE against the clean L2 optimum X* (the run's ``clean-l2-optimum`` reference); "DCS at X*":
within ``--bound`` metres.  Usage: ``python benchmarks/recipe_speed_bench.py
[-o benchmarks/recipe_speed.md] [--cases INTEL-sesync:0.5 ...] [--seed N] [--reps N]
[--gnc-timeout S]``.  Times are the minimum over ``--reps`` alternating runs, 1 thread.
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from emit import finish  # noqa: E402
from fairness import gtsam_native, write_plain  # noqa: E402
from rbench import api  # noqa: E402
from rbench.api import MethodSpec, SolveOptions  # noqa: E402

CASES = tuple(f"{ds}:{r}" for ds in ("INTEL-sesync", "M3500", "sphere2500")
              for r in (0.1, 0.5, 0.8))


def _run(dataset, outliers, method, init, adapter="numpy", preset=None, timeout_s=None):
    spec = api.RunSpec(dataset=dataset, outliers=outliers, method=MethodSpec.parse(method),
                       adapter=adapter, reference="clean-l2-optimum", preset=preset,
                       options=SolveOptions(initial=init, timeout_s=timeout_s))
    return api.run(spec).record


def _seconds(rec) -> float:
    """Initial guess plus solve: the run's time once its file is read."""
    return (rec.init_time_s or 0.0) + (rec.solver_time_s or 0.0)


def _ok_ate(rec) -> float | None:
    return rec.ate_trans_m if rec.status in api.OK_STATUSES else None


def _dcs_native(inst, ref_poses, path):
    """GTSAM DCS natively on the instance's file: ``(seconds, ATE vs X*)``."""
    from threadpoolctl import threadpool_limits

    g = inst.graph
    kernel = MethodSpec.parse("dcs").make_kernel(g.tangent_dim)
    with threadpool_limits(limits=1):
        n = gtsam_native(path, g.dim, kernel, SolveOptions())
    P = np.array([n.poses[int(i)] for i in range(g.n_poses)])
    return n.solver_time_s, api.ate(g.dim, P, ref_poses).trans_rmse_m


def _verdict(ate_m, seconds, dcs_s, gnc_s, dcs_at_opt: bool, bound: float) -> str:
    """The goal for one method on one instance: where DCS reaches X*, reach it too within
    2x DCS's time (``met``), reach it slower (``slower``) or not at all (``misses X*``: a
    fast wrong answer does not meet a speed goal); elsewhere be no slower than GTSAM's GNC
    (``met`` / ``slower``)."""
    if not dcs_at_opt:
        return "met" if seconds <= gnc_s else "slower"
    if ate_m is None or ate_m > bound:
        return "misses X*"
    return "met" if seconds <= 2 * dcs_s else "slower"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", type=Path, default=None)
    ap.add_argument("--cases", nargs="+", default=list(CASES), metavar="DATASET:RATIO")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--reps", type=int, default=2)
    ap.add_argument("--gnc-timeout", type=float, default=120.0)
    ap.add_argument("--bound", type=float, default=0.05,
                    help="metres from X* within which DCS counts as reaching it")
    args = ap.parse_args(argv)
    t0, load0 = time.perf_counter(), os.getloadavg()[0]
    rows, verdicts = [], []
    with tempfile.TemporaryDirectory(prefix="rbench-recipe-") as tmp:
        for case in args.cases:
            ds, ratio = case.split(":")
            out = api.OutlierSpec(ratio=float(ratio), seed=args.seed)
            inst = api.build_instance(api.RunSpec(dataset=ds, outliers=out))
            ref = api.resolve_reference(inst, "clean-l2-optimum")
            path = os.path.join(tmp, f"{ds}-{ratio}.g2o")
            write_plain(inst.graph, path, gtsam_3d=True)
            best: dict[str, tuple] = {}
            for _ in range(args.reps):                  # alternating, minimum time
                for col, run in (
                        ("recipe", lambda: _run(ds, out, "gnc-tls-fast-gate", "robust-chordal")),
                        ("preset", lambda: _run(ds, out, "gnc-tls-fast-gate", "robust-chordal",
                                                preset="robust-start")),
                        ("dcs", lambda: _dcs_native(inst, ref.poses, path))):
                    got = run()
                    s, a = got if col == "dcs" else (_seconds(got), _ok_ate(got))
                    if col not in best or s < best[col][0]:
                        best[col] = (s, a)
            gnc = _run(ds, out, "gnc-tls", "file", adapter="gtsam", timeout_s=args.gnc_timeout)
            gnc_s, gnc_a = _seconds(gnc), _ok_ate(gnc)
            (rs, ra), (ps, pa), (ds_s, ds_a) = best["recipe"], best["preset"], best["dcs"]
            at_opt = ds_a is not None and ds_a <= args.bound
            gnc_cell = (f"{gnc_a:.3g} ({gnc_s:.1f} s)" if gnc_a is not None
                        else f"{gnc.status} (> {gnc_s:.0f} s)")
            verdict = [_verdict(a, s, ds_s, gnc_s, at_opt, args.bound)
                       for s, a in ((rs, ra), (ps, pa))]
            verdicts.append((verdict, at_opt))
            f = lambda a: "-" if a is None else f"{a:.3g}"  # noqa: E731
            rows.append(
                f"| {ds} | {float(ratio):g} | {f(ra)} ({rs:.2f} s) | {f(pa)} ({ps:.2f} s) | "
                f"{f(ds_a)} ({ds_s:.2f} s) | {'yes' if at_opt else 'no'} | {gnc_cell} | "
                f"{rs / ds_s:.1f}x | {ps / ds_s:.1f}x | {rs / gnc_s:.2f}x | {ps / gnc_s:.2f}x | "
                f"{verdict[0]} | {verdict[1]} |")
            print(rows[-1], file=sys.stderr, flush=True)
    n_opt = sum(1 for _, o in verdicts if o)

    def count(k: int, what: str, at_opt: bool) -> int:
        return sum(1 for v, o in verdicts if o == at_opt and v[k] == what)

    body = [
        "| dataset | R | recipe: ATE (m) (s) | robust-start: ATE (s) | GTSAM DCS native: ATE (s) "
        "| DCS at X* | GTSAM GNC: ATE (s) | recipe / DCS | robust-start / DCS | recipe / GNC "
        "| robust-start / GNC | recipe: goal | robust-start: goal |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|", *rows, "",
        f"Where DCS reaches X* (within {args.bound:g} m; {n_opt} of {len(verdicts)}): the "
        f"recipe reaches it too within 2x DCS's time in {count(0, 'met', True)}, slower in "
        f"{count(0, 'slower', True)}, and misses X* in {count(0, 'misses X*', True)}; "
        f"robust-start: {count(1, 'met', True)}, {count(1, 'slower', True)} and "
        f"{count(1, 'misses X*', True)}.  Elsewhere ({len(verdicts) - n_opt}): no slower than "
        f"GTSAM's GNC: the recipe in {count(0, 'met', False)}, robust-start in "
        f"{count(1, 'met', False)}."]
    return finish("recipe_speed_bench.py", argv, t0, load0,
                  f"random outliers, seed {args.seed}; times: initial guess + solve (DCS: "
                  f"optimize()), minimum of {args.reps} alternating runs, 1 thread; GTSAM GNC "
                  f"one run, timeout {args.gnc_timeout:g} s", body, args.output)


if __name__ == "__main__":
    raise SystemExit(main())

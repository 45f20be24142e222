"""Robust chordal's speed (issue 25): the ``robust-chordal`` start as it runs by default --
loop closures weighted below 1e-3 left out of the linear solves (the floor) and the first,
all-edges solve by conjugate gradients -- against the same start with the first solve
factored (``robust-chordal?cg=0``), without the floor either (``robust-chordal?floor=0&cg=0``), and against the clean graph's chordal start plus its L2 solve
(the issue's yardstick: robust chordal should cost at most 10x that), on the same corrupted
instances, side by side in one run.  Start quality: ATE of the start
against the run's reference (ground truth where there is one, else the clean L2 optimum)
and the share of true loop closures outside the chi2(0.99) gate there.

Usage: ``python benchmarks/robust_chordal_bench.py [-o benchmarks/robust_chordal.md]
[--cases M3500:0.8 ...] [--seed N] [--reps N]``.  NumPy engine, one thread; each time is
the minimum over ``--reps`` alternating runs (the machine is noisy).
"""
from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

from emit import finish
from rbench import api
from rbench.api import MethodSpec

CASES = tuple(f"{ds}:{r}" for ds in ("INTEL-sesync", "M3500", "sphere2500")
              for r in (0.1, 0.3, 0.5, 0.8))
#: (column, init): the default first
STARTS = (("default", "robust-chordal"),
          ("factored", "robust-chordal?cg=0"),
          ("no floor", "robust-chordal?floor=0&cg=0"))


def _start(dataset, outliers, init, seed):
    """The run record of a one-iteration L2 solve from ``init``: its init_* fields are the
    start's time and quality (the solve itself is not what is measured)."""
    spec = api.RunSpec(dataset=dataset, outliers=api.OutlierSpec(ratio=outliers, seed=seed),
                       method=MethodSpec.parse("l2"),
                       options=api.SolveOptions(initial=init, max_iterations=1))
    return api.run(spec).record


def _compare(new, old) -> str:
    """``same``, ``better`` or ``WORSE``: the start ``new`` against ``old``, by ATE₀ (1e-6 m apart counts) and the share of true loop closures over the gate."""
    da = new.init_ate_trans_m - old.init_ate_trans_m
    dg = new.init_true_loops_over_gate - old.init_true_loops_over_gate
    if da > 1e-6 or dg > 0:
        return "WORSE"
    return "better" if da < -1e-6 or dg < 0 else "same"


def _clean(dataset):
    """Seconds of the clean graph's chordal start plus its L2 solve to convergence."""
    rec = api.run(api.RunSpec(dataset=dataset, method=MethodSpec.parse("l2"),
                              options=api.SolveOptions(initial="chordal"))).record
    return rec.init_time_s + rec.solver_time_s


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", type=Path, default=None)
    ap.add_argument("--cases", nargs="+", default=list(CASES))
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--reps", type=int, default=2)
    args = ap.parse_args(argv)
    t0, load0 = time.perf_counter(), os.getloadavg()[0]
    clean: dict[str, float] = {}
    rows, worst, verdicts = [], 0.0, {}
    for case in args.cases:
        ds, ratio = case.split(":")
        if ds not in clean:
            clean[ds] = min(_clean(ds) for _ in range(args.reps))
        best: dict[str, object] = {}
        for _ in range(args.reps):                      # alternating, minimum time
            for col, init in STARTS:
                rec = _start(ds, float(ratio), init, args.seed)
                if col not in best or rec.init_time_s < best[col].init_time_s:
                    best[col] = rec
        new, fac, old = (best[c] for c, _ in STARTS)
        ratio_clean = new.init_time_s / clean[ds]
        worst = max(worst, ratio_clean)
        pair = f"{_compare(new, fac)} / {_compare(new, old)}"
        verdicts[pair] = verdicts.get(pair, 0) + 1
        rows.append(
            f"| {ds} | {float(ratio):g} | {new.outliers} | {old.init_time_s:.2f} | "
            f"{fac.init_time_s:.2f} | {new.init_time_s:.2f} | "
            f"{old.init_time_s / new.init_time_s:.1f}x | "
            f"{clean[ds]:.3f} | {ratio_clean:.1f}x | {old.init_ate_trans_m:.4f} / "
            f"{100 * old.init_true_loops_over_gate:.2f} % | {new.init_ate_trans_m:.4f} / "
            f"{100 * new.init_true_loops_over_gate:.2f} % | {pair} |")
    body = [
        "| dataset | R | outliers n | no floor, factored (s) | floor, factored (s) | "
        "default: floor, CG first (s) | speed-up on no floor | clean chordal + L2 (s) | "
        "default / clean | ATE₀ (m) / true LC over gate, no floor | default | "
        "default vs factored / vs no floor |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|", *rows, "",
        f"Largest ratio of the default to the clean chordal + L2 solve: {worst:.1f}x "
        "(issue 25's goal: <= 10x; moonshot 3x).  Default start against the floor factored / "
        "against no floor: " + ", ".join(f"{v} {k}" for k, v in sorted(verdicts.items()))
        + " (same: ATE₀ within 1e-6 m and the same share of true loop closures over the gate; "
        "better: neither worse and one lower; worse: either higher)."]
    return finish("robust_chordal_bench.py", argv, t0, load0,
                  f"NumPy engine, 1 thread, seed {args.seed}, random outliers, minimum of "
                  f"{args.reps} alternating runs", body, args.output)


if __name__ == "__main__":
    raise SystemExit(main())

"""``benchmarks/crosscheck_bench.py``'s pure helpers: the per-instance summary line says
"all agree" only when no run of a method that several adapters ran is flagged, failed or
kept another tp/fp count, and names each disagreement otherwise; the table shows missing
values as ``-``.  (The runs themselves are the benchmark's, not a test's.)"""
from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
bench = __import__("crosscheck_bench")


def _row(method="gnc-tls", adapter="g2o", status="converged", flag=None, tp=700, fp=0,
         baseline="numpy (g2o)", **kw):
    r = {"method": method, "adapter": adapter, "status": status, "iterations": 12,
         "gnc_outer": 3, "residual": "g2o" if "g2o" in adapter else "log",
         "solver_time_s": 1.5, "dpose_m": 1e-9, "ate_between_m": 1e-10, "cost_rel": 1e-12, "first_rel": None,
         "inliers_differ": 0, "flag": flag, "tp": tp, "fp": fp, "baseline": baseline,
         "message": ""}
    return {**r, **kw}


def _base(method="gnc-tls", conv="log", **kw):
    return _row(method, f"numpy ({conv})", baseline=None, dpose_m=None, ate_between_m=None,
                cost_rel=None, inliers_differ=None, **kw)


def test_all_agree():
    rows = [_base(), _base(conv="g2o"), _row(), _row(adapter="gtsam", baseline="numpy (log)")]
    assert bench.summary(rows) == "all agree"


def test_a_flagged_run_is_named_with_its_numbers():
    rows = [_base(), _row(flag="inliers", inliers_differ=24, cost_rel=3e-8, dpose_m=0.4)]
    line = bench.summary(rows)
    assert line.startswith("gnc-tls @ g2o vs numpy (g2o): inliers")
    assert "24 inliers differ" in line and "+3.0e-08" in line


def test_a_timeout_is_listed_and_skipped_runs_are_not():
    rows = [_base(), _row(status="timeout", flag="cost", cost_rel=0.5),
            _row(adapter="ceres", status="unsupported", flag=None)]
    assert bench.summary(rows) == "gnc-tls @ g2o: timeout"


def test_a_method_only_one_adapter_runs_is_not_compared():
    rows = [_base(method="sc"), _row(method="sc", adapter="gtsam", status="unsupported"),
            _row(method="sc", adapter="g2o", status="unsupported")]
    assert bench.summary(rows) == "all agree"


def test_different_tp_fp_within_a_convention_is_a_disagreement():
    line = bench.summary([_base(), _row(adapter="gtsam", baseline="numpy (log)", tp=690)])
    assert line == "gnc-tls: tp/fp differ across adapters (numpy (log) 700/0, gtsam 690/0)"


def test_different_tp_fp_between_conventions_is_noted_apart():
    line = bench.summary([_base(), _base(conv="g2o", tp=690, fp=3), _row(tp=690, fp=3)])
    assert line == "gnc-tls: tp/fp differ between residual conventions (log 700/0, g2o 690/3)"


def test_table_marks_flags_and_missing_values():
    lines = bench.table([_base(), _row(flag="cost", cost_rel=-2e-3)])
    assert lines[0].startswith("| method | adapter | status |")
    assert len(lines) == 4
    assert "| - |" in lines[2] and "**cost**" in lines[3] and "-2.0e-03" in lines[3]

"""``rbench check``: the comparison rules on hand-made measurements, then the whole check
end to end on a small generated world (real sweeps, real adapters): a baseline from one
run; a worse method (a huge DCS threshold), a slowed adapter and a changed inlier set each
fail it, naming the metric; the same check again passes; files, ``--update`` and exit
statuses.

The slowed adapter and the changed inlier set come from ``tweak``, a third-party adapter
registered through the ``rbench.adapters`` entry point (as tests/test_adapter_contract.py
does): rbench's NumPy engine, changed by RBENCH_TEST_TWEAK.
"""
import dataclasses
import json
import os
import time
from importlib import metadata
from xml.etree import ElementTree as ET

import numpy as np
import pytest
from click.testing import CliRunner

from adapters.numpy_irls.adapter import NumpyAdapter
from rbench.robust.methods import STRATEGIES
from rbench.solve import interface as adapter_mod
from rbench.solve.backend import Backend, BaseProblem
from rbench.solve.interface import NATIVE, Capabilities, Support
from rbench import check
from rbench.check import (BETTER, CHANGED, FASTER, MISSING, NEW, SLOWER, UNREPRODUCIBLE,
                          WITHIN, WORSE, Measurement, Tolerance)
from rbench.cli import main
from rbench.errors import ConfigError

TOL = dict(check.DEFAULT_TOLERANCES)


def m(**kw) -> Measurement:
    base = dict(id="d|clean|dcs|numpy", spec_hash="h" * 64, status="converged",
                iterations=7, cost=12.5, ate_trans_m=1.0, ate_rot_deg=0.5, precision=1.0,
                recall=0.5, rejected=(10, 11, 12), solver_time_s=1.0, time_ratio=20.0,
                outliers=(10, 11, 12, 13))
    return Measurement(**{**base, **kw})


def verdicts(b, c, tol=TOL) -> dict:
    return {f.metric: f.verdict for f in check.compare_run(b, c, tol)}


# ------------------------------------------------------------------ comparison rules
def test_equal_runs_have_no_findings():
    assert check.compare_run(m(), m(), TOL) == []
    assert check.compare({"a": m(id="a")}, {"a": m(id="a")}, TOL) == [
        f for f in check.compare({"a": m(id="a")}, {"a": m(id="a")}, TOL)
        if f.metric == "adapter_time" and f.verdict == WITHIN]


def test_any_move_beyond_tolerance_fails_whichever_way():
    tol = {**TOL, "ate_trans_m": Tolerance(abs=0.01, rel=0.1)}      # allowed: 0.01 + 0.1
    assert verdicts(m(), m(ate_trans_m=1.109), tol) == {"ate_trans_m": WITHIN}
    assert verdicts(m(), m(ate_trans_m=1.111), tol) == {"ate_trans_m": WORSE}
    assert verdicts(m(), m(ate_trans_m=0.889), tol) == {"ate_trans_m": BETTER}
    assert verdicts(m(ate_trans_m=0.0), m(ate_trans_m=0.011), tol) == {"ate_trans_m": WORSE}
    for v in (WORSE, BETTER, CHANGED, SLOWER, FASTER, MISSING, NEW, UNREPRODUCIBLE):
        assert check.Finding("r", "x", v, "", "").fails
    assert not check.Finding("r", "x", WITHIN, "", "").fails


def test_default_tolerances_see_a_five_percent_change():
    for field in ("cost", "ate_trans_m", "ate_rot_deg"):
        x = getattr(m(), field)
        assert verdicts(m(), m(**{field: x * 1.05}))[field] != WITHIN
        assert verdicts(m(), m(**{field: x * (1 + 1e-4)}))[field] != WITHIN
        assert verdicts(m(), m(**{field: x * (1 + 1e-9)}))[field] == WITHIN


def test_cost_iterations_and_spec_change_without_direction():
    assert verdicts(m(), m(cost=12.0)) == {"cost": CHANGED}
    assert verdicts(m(), m(iterations=6)) == {"iterations": CHANGED}
    assert verdicts(m(), m(spec_hash="g" * 64)) == {"spec_hash": CHANGED}


def test_precision_and_recall_are_better_higher():
    assert verdicts(m(), m(precision=0.9))["precision"] == WORSE
    assert verdicts(m(), m(recall=0.6))["recall"] == BETTER


def test_null_stays_null_and_null_against_a_number_is_a_change():
    assert "precision" not in verdicts(m(precision=None), m(precision=None))
    (f,) = [f for f in check.compare_run(m(precision=None), m(precision=0.5), TOL)
            if f.metric == "precision"]
    assert (f.verdict, f.baseline, f.current) == (CHANGED, "null", "0.5")
    assert verdicts(m(), m(ate_trans_m=None))["ate_trans_m"] == CHANGED


def test_status_rank():
    assert verdicts(m(), m(status="failed"))["status"] == WORSE
    assert verdicts(m(), m(status="max-iterations"))["status"] == WORSE
    assert verdicts(m(status="timeout"), m())["status"] == BETTER


def test_rejected_set():
    accept_outlier = m(rejected=(10, 11))
    assert verdicts(m(), accept_outlier)["rejected"] == WORSE
    reject_inlier = m(rejected=(5, 10, 11, 12))
    assert verdicts(m(), reject_inlier)["rejected"] == WORSE
    # every flipped edge on its right side (labels): better, and still a failure
    assert verdicts(m(), m(rejected=(10, 11, 12, 13)))["rejected"] == BETTER
    assert verdicts(m(rejected=(5, 10)), m(rejected=(10, 11)))["rejected"] == BETTER
    assert verdicts(m(), m(rejected=(5, 10, 11, 12, 13)))["rejected"] == CHANGED   # mixed
    # without labels a change has no direction
    assert verdicts(m(), m(rejected=(10, 11, 12, 13), outliers=None))["rejected"] == CHANGED
    tol = {**TOL, "rejected": Tolerance(abs=2)}
    assert verdicts(m(), reject_inlier, tol)["rejected"] == WITHIN
    assert verdicts(m(), m(rejected=None))["rejected"] == CHANGED
    (f,) = [f for f in check.compare_run(m(), reject_inlier, TOL) if f.metric == "rejected"]
    assert f.change == "+1 rejected (5)" and f.baseline == "3 rejected"


def test_time_ratio_is_a_factor_either_way_above_its_floor():
    tol = {**TOL, "time_ratio": Tolerance(factor=3.0, floor=5.0)}
    assert verdicts(m(), m(time_ratio=59), tol) == {"time_ratio": WITHIN}    # x2.95 < x3
    assert verdicts(m(), m(time_ratio=61), tol) == {"time_ratio": SLOWER}
    assert verdicts(m(), m(time_ratio=6), tol) == {"time_ratio": FASTER}
    assert verdicts(m(), m(time_ratio=None), tol) == {}
    # below the floor (5 yardsticks) a run's time is noise: 0.5 -> 4 is x1
    assert verdicts(m(time_ratio=0.5), m(time_ratio=4), tol) == {"time_ratio": WITHIN}


def test_an_adapters_summed_time_is_checked():
    b = {f"r{i}": m(id=f"d|clean|m{i}|numpy", time_ratio=1.0) for i in range(4)}
    b["g"] = m(id="d|clean|dcs|gtsam", time_ratio=10.0)
    slow = {k: dataclasses.replace(v, time_ratio=v.time_ratio * (2.5 if "numpy" in v.id
                                                                  else 1.0))
            for k, v in b.items()}
    found = {f.run: f.verdict for f in check.compare(b, slow, TOL)
             if f.metric == "adapter_time"}
    assert found == {"adapter numpy (4 runs)": SLOWER, "adapter gtsam (1 runs)": WITHIN}


def test_repeats_that_disagree_fail():
    spread = {"cost": 0.0, "ate_trans_m": 1e-3, "iterations": 0, "status": 0, "rejected": 0}
    assert verdicts(m(spread=spread), m(spread=spread))["repeats"] == UNREPRODUCIBLE
    ok = {**spread, "ate_trans_m": 1e-12}
    assert "repeats" not in verdicts(m(spread=ok), m(spread=ok))


def test_missing_and_new_runs_both_fail():
    a, b, c = m(id="a"), m(id="b"), m(id="c")
    found = [f for f in check.compare({"a": a, "b": b}, {"b": b, "c": c}, TOL)
             if f.metric == "run"]
    assert [(f.run, f.verdict) for f in found] == [("a", MISSING), ("c", NEW)]
    assert found[0].current == "not run"


def test_rejected_ranges_round_trip():
    edges = (3, 17, 18, 19, 20, 5453, 5454, 8383)
    assert check.encode_ranges(edges) == "3, 17-20, 5453-5454, 8383"
    assert check.decode_ranges(check.encode_ranges(edges)) == edges
    assert check.encode_ranges(()) == "" and check.decode_ranges("") == ()


def test_measurement_json_round_trip():
    x = m(ratio_range=(1.5, 2.5), spread={"cost": 0.0, "status": 0})
    back = Measurement.from_json(x.id, json.loads(json.dumps(x.to_json())))
    assert back == x and back.outliers is None      # labels are not stored
    assert x.to_json()["rejected"] == "10-12" and x.to_json()["rejected_count"] == 3


def test_renderers():
    b = {"a": m(id="a"), "b": m(id="b")}
    c = {"b": m(id="b", ate_trans_m=2.0, time_ratio=0.5)}
    cfg = check.CheckConfig(sweep=type("S", (), {"path": "x.toml"})())
    res = check.CheckResult(cfg, c, check.compare(b, c, TOL), "base.json",
                            {"created_at_utc": "today", "host": "h"},
                            check.Yardstick((0.08, 0.09, 0.1)))
    assert res.exit_status == check.EXIT_CHANGED
    text = check.render_text(res)
    assert "\x1b[" not in text and "\x1b[" in check.render_text(res, colour=True)
    assert "yardstick 90.0 ms" in text
    row = next(line for line in text.splitlines() if "ate_trans_m" in line)
    assert row.split()[:7] == ["changed", "(worse)", "b", "ate_trans_m", "1", "2", "+1"]
    assert "not run" in text and "missing" in text
    md = check.render_markdown(res)
    assert "| changed (worse) | b | ate_trans_m | 1 | 2 |" in md
    assert "rbench check --update" in md
    root = ET.fromstring(check.render_junit(res))
    suite = root.find("testsuite")
    assert suite.get("failures") == "2"
    assert {c.get("name") for c in suite.iter("testcase")} == {"a", "b"}


# ------------------------------------------------------------------ config and baseline
def test_config_errors(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text('datasets = ["manhattan2d-1k"]\n[[methods]]\nname = "l2"\n')
    with pytest.raises(ConfigError, match="needs a \\[check\\] table"):
        check.load_config(str(p))
    p.write_text(p.read_text() + "[check]\nrepeat = 2\n")
    with pytest.raises(ConfigError, match="check.repeat = 2: unknown key"):
        check.load_config(str(p))
    base = 'datasets = ["manhattan2d-1k"]\n[[methods]]\nname = "l2"\n[check]\n'
    p.write_text(base + 'time_reference = { method = "l2" }\n')
    with pytest.raises(ConfigError, match="time_reference is gone"):
        check.load_config(str(p))
    p.write_text(base + '[check.tolerances]\ntime_ratio = {factor = 0.5}\n')
    with pytest.raises(ConfigError, match="a factor >= 1"):
        check.load_config(str(p))
    p.write_text(base + '[check.tolerances]\ntime_ratio = {factor = 2, floor_s = 0.5}\n')
    with pytest.raises(ConfigError, match="floor_s is gone"):
        check.load_config(str(p))
    p.write_text(base + 'yardstick_repeats = 0\n')
    with pytest.raises(ConfigError, match="yardstick_repeats = 0: an integer >= 1"):
        check.load_config(str(p))


def test_the_yardstick_times_a_fixed_factorization():
    from rbench.check import yardstick

    ts = yardstick.timings(2)
    assert len(ts) == 2 and min(ts) > 0
    y = check.Yardstick((0.1, 0.3, 0.2))
    assert y.seconds == 0.2 and y.spread == pytest.approx(3.0)
    assert {k: y.to_json()[k] for k in ("timings", "fastest", "slowest")} == {
        "timings": 3, "fastest": 0.1, "slowest": 0.3}
    with yardstick.Sampler(every_s=0.01) as s:          # samples while the sweeps run
        deadline = time.monotonic() + 60
        while not s.timings and time.monotonic() < deadline:
            time.sleep(0.05)
    assert s.timings and min(s.timings) > 0


def test_a_missing_dataset_is_a_user_error(tmp_path, monkeypatch):
    monkeypatch.setenv("RBENCH_DATA_PATH", str(tmp_path))
    monkeypatch.setenv("RBENCH_CACHE", str(tmp_path / "cache"))
    p = tmp_path / "c.toml"
    p.write_text('datasets = ["M3500"]\n[[methods]]\nname = "l2"\n[check]\n')
    with pytest.raises(ConfigError, match="dataset M3500 is (fetchable|missing) here: point "
                                          "RBENCH_DATA_PATH"):
        check.load_config(str(p))


def test_shipped_ci_config_loads(data_dir):
    from rbench.solve.interface import discover

    ceres = discover()["ceres"].obj.available()
    if not ceres.ok and os.environ.get("RBENCH_REQUIRE_CERES") != "1":
        pytest.skip(f"ceres: {ceres.reason}")
    cfg = check.load_config("ci")
    assert cfg.repeats >= 3 and {s.adapter for s in cfg.sweep.runs} == {
        "numpy", "gtsam", "g2o", "ceres"}


def test_the_baseline_holds_like_for_like():
    """The committed baseline's like-for-like guard (configs/ci.toml): the reference
    ``gnc-tls`` runs on all four adapters on a corrupted instance, and on every instance
    each adapter keeps the same inlier set.  A baseline re-made after a change that parts
    one library from the others fails here, not only in a later ``rbench check``."""
    from collections import defaultdict
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "results" / "baseline.json"
    runs = json.loads(path.read_text())["runs"]
    rejected = defaultdict(dict)
    for key, run in runs.items():
        dataset, outliers, method, adapter = key.split("|")
        if method == "gnc-tls":
            rejected[(dataset, outliers)][adapter] = run["rejected"]
    corrupted = [k for k in rejected if k[1] != "clean"]
    assert corrupted, "no corrupted instance guards gnc-tls across adapters"
    for inst, by_adapter in rejected.items():
        assert set(by_adapter) == {"numpy", "gtsam", "g2o", "ceres"}, inst
        assert len(set(by_adapter.values())) == 1, (inst, by_adapter)


def test_baseline_errors(tmp_path):
    with pytest.raises(ConfigError, match="no baseline at .*rbench check --update"):
        check.read_baseline(tmp_path / "none.json")
    p = tmp_path / "b.json"
    p.write_text("{")
    with pytest.raises(ConfigError, match="not JSON"):
        check.read_baseline(p)
    p.write_text("{}")
    with pytest.raises(ConfigError, match="not an rbench check baseline"):
        check.read_baseline(p)


# ------------------------------------------------------------------ end to end
class Tweak(Backend):
    """rbench's NumPy engine as a third-party adapter, changed by RBENCH_TEST_TWEAK:
    ``sleep=S`` sleeps S seconds inside its solve (its solver time includes the sleep);
    ``flip`` accepts the first outlier it rejected (weight 1; the poses are the same).
    Its "library" is the NumPy engine's whole solve, so every strategy is native here."""

    name = "tweak"

    def __init__(self):
        self._engine = NumpyAdapter()

    def available(self):
        return self._engine.available()

    def capabilities(self):
        return Capabilities(strategies={s: Support(NATIVE) for s in STRATEGIES})

    def problem(self, job):
        return _Tweaked(self._engine, job)


class _Tweaked(BaseProblem):
    def __init__(self, engine, job):
        self.engine, self.job = engine, job

    def native(self):
        how = os.environ.get("RBENCH_TEST_TWEAK", "")
        t0 = time.perf_counter()
        if how.startswith("sleep="):
            time.sleep(float(how.partition("=")[2]))
        j = self.job
        r = self.engine.solve(j.graph, j.method, j.options)
        r = dataclasses.replace(r, solver_time_s=time.perf_counter() - t0)
        if how == "flip" and r.weights is not None:
            w = np.array(r.weights, float)
            g = j.graph
            hits = np.flatnonzero(g.loop_mask & g.is_outlier & (w < 0.5))
            w[hits[:1]] = 1.0
            r = dataclasses.replace(r, weights=w)
        return r


CONFIG = '''
name = "tiny-check"
datasets = ["synthetic:manhattan2d?n=120&seed=3"]
adapters = ["numpy", "tweak"]
seeds = [1]
[outliers]
ratio = [0.0, 0.3]
[[methods]]
name = "l2"
[[methods]]
name = "dcs"
threshold = PHI
[[exclude]]
ratio = 0.3
method = "l2"
[[exclude]]
adapter = "tweak"
method = "l2"
[check]
repeats = 2
jobs = 2
[check.tolerances]
time_ratio = { factor = 3.0, floor = 1.0 }
adapter_time = { factor = 10.0 }   # sums of millisecond runs: noisy under load
'''
RUNS = 5          # clean: l2, dcs, dcs@tweak; 30 %: dcs, dcs@tweak
SLOW = "tiny|random 0.3 seed 1|dcs|tweak"


@pytest.fixture(scope="module")
def plugin():
    real = metadata.entry_points
    ep = metadata.EntryPoint("tweak", f"{__name__}:Tweak", adapter_mod.ENTRY_POINT_GROUP)

    def eps(**kw):
        found = real(**kw)
        return list(found) + [ep] if kw.get("group") == adapter_mod.ENTRY_POINT_GROUP else found

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(metadata, "entry_points", eps)
        mp.delenv("RBENCH_TEST_TWEAK", raising=False)
        yield mp


def config(path, phi=1.0, text=CONFIG):
    p = path / f"check-{phi:g}.toml"
    p.write_text(text.replace("PHI", repr(float(phi))))
    return str(p)


def rbench_check(*args):
    r = CliRunner().invoke(main, ["check", *map(str, args)])
    assert r.exception is None or isinstance(r.exception, SystemExit), r.output
    return r


@pytest.fixture(scope="module")
def baseline(plugin, tmp_path_factory):
    d = tmp_path_factory.mktemp("check")
    b = d / "baseline.json"
    r = rbench_check("--config", config(d), "--baseline", b, "--update")
    assert r.exit_code == 0, r.output
    return d, b, json.loads(b.read_text())


def ids(doc) -> set:
    return {k.replace("synthetic:manhattan2d?n=120&seed=3", "tiny") for k in doc["runs"]}


def regressions(junit_path) -> dict:
    """``{testcase name: [failure types]}`` of a JUnit file (names shortened)."""
    suite = ET.parse(junit_path).getroot().find("testsuite")
    return {c.get("name").replace("synthetic:manhattan2d?n=120&seed=3", "tiny"):
            [f.get("type") for f in c.findall("failure")] for c in suite.iter("testcase")}


def test_baseline_file(baseline):
    _, path, doc = baseline
    assert doc["format"] == check.BASELINE_FORMAT and len(doc["runs"]) == RUNS
    assert SLOW in ids(doc) and "tiny|clean|l2|numpy" in ids(doc)
    for k in ("rbench_commit", "versions", "host", "cpu_model", "created_at_utc"):
        assert k in doc
    assert "gtsam" in doc["versions"] and "numpy" in doc["versions"]
    text = path.read_text()
    assert text == json.dumps(doc, indent=1, sort_keys=True) + "\n"
    run = next(v for k, v in doc["runs"].items() if k.endswith("0.3 seed 1|dcs|numpy"))
    assert run["rejected_count"] > 0 and run["precision"] is not None
    assert all(not any(v["spread"].values()) for v in doc["runs"].values())  # identical repeats
    assert doc["yardstick"]["seconds"] > 0 and doc["yardstick"]["timings"] >= 10


def test_the_same_check_passes_and_writes_its_files(baseline):
    d, b, _ = baseline
    md, xml = d / "out" / "check.md", d / "out" / "check.xml"
    r = rbench_check("--config", config(d), "--baseline", b, "--markdown", md, "--junit", xml)
    assert r.exit_code == check.EXIT_OK, r.output
    assert "no change" in r.stdout and "\x1b[" not in r.stdout
    assert check.QUIET in r.stdout and check.QUIET in md.read_text()
    assert list(regressions(xml).values()) == [[]] * (RUNS + 2)     # + 2 adapter totals


def test_a_worse_method_fails_on_ate_detection_and_inlier_set(baseline):
    d, b, _ = baseline
    xml = d / "worse.xml"
    r = rbench_check("--config", config(d, phi=1e6), "--baseline", b, "--junit", xml)
    assert r.exit_code == check.EXIT_CHANGED, r.output
    failed = regressions(xml)["tiny|random 0.3 seed 1|dcs|numpy"]
    assert {"ate_trans_m", "recall", "rejected"} <= set(failed)
    assert "CHANGED" in r.stdout and "ate_trans_m" in r.stdout


def tweaked(baseline, plugin, how: str):
    """The check against the baseline with the tweak adapter changed by ``how``:
    ``(result, {run: failure types} of the runs that failed)``."""
    d, b, _ = baseline
    xml = d / f"{how.partition('=')[0]}.xml"
    plugin.setenv("RBENCH_TEST_TWEAK", how)
    try:
        r = rbench_check("--config", config(d), "--baseline", b, "--junit", xml)
    finally:
        plugin.delenv("RBENCH_TEST_TWEAK")
    assert r.exit_code == check.EXIT_CHANGED, r.output
    return r, {k: v for k, v in regressions(xml).items() if v}


def test_a_slowed_adapter_fails_on_time(baseline, plugin):
    r, failed = tweaked(baseline, plugin, "sleep=2.5")
    assert failed == {SLOW: ["time_ratio"], "tiny|clean|dcs|tweak": ["time_ratio"],
                      "adapter tweak (2 runs)": ["adapter_time"]}
    row = next(line for line in r.stdout.splitlines() if "time_ratio" in line)
    assert "x3" in row                                  # the tolerance is printed


def test_a_changed_inlier_set_fails(baseline, plugin):
    r, failed = tweaked(baseline, plugin, "flip")
    assert list(failed) == [SLOW] and "rejected" in failed[SLOW]
    assert "ate_trans_m" not in failed[SLOW]           # same poses: only detection moved
    assert "-1 accepted" in r.stdout


def test_missing_and_new_runs(baseline):
    d, b, _ = baseline
    text = CONFIG.replace('adapters = ["numpy", "tweak"]', 'adapters = ["numpy"]')
    text = text.replace('name = "l2"', 'name = "l2"\n[[methods]]\nname = "cauchy"')
    r = rbench_check("--config", config(d, text=text), "--baseline", b)
    assert r.exit_code == check.EXIT_CHANGED, r.output
    lines = r.stdout.splitlines()
    assert sum("not run" in line and "missing" in line for line in lines) == 2
    assert sum("not in the baseline" in line and "new" in line for line in lines) == 2


def test_update_rewrites_and_prints_the_diff(baseline, tmp_path):
    d, b, doc = baseline
    copy = tmp_path / "baseline.json"
    copy.write_text(b.read_text())
    r = rbench_check("--config", config(d, phi=1e6), "--baseline", copy, "--update")
    assert r.exit_code == check.EXIT_OK, r.output
    assert "baseline updated" in r.stdout and "ate_trans_m" in r.stdout
    assert "spec_hash" in r.stdout                      # the threshold changed the spec
    new = json.loads(copy.read_text())
    assert set(new["runs"]) == set(doc["runs"]) and new != doc
    r = rbench_check("--config", config(d, phi=1e6), "--baseline", copy)
    assert r.exit_code == check.EXIT_OK, r.output


def test_user_errors_exit_1(baseline, tmp_path):
    d, _, _ = baseline
    r = rbench_check("--config", config(d), "--baseline", tmp_path / "none.json")
    assert r.exit_code == check.EXIT_ERROR
    assert "no baseline at" in r.output and "rbench check --update" in r.output
    r = rbench_check("--config", tmp_path / "missing.toml")
    assert r.exit_code == check.EXIT_ERROR and "no such sweep file" in r.output

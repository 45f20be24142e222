"""The rbench command line, through click's CliRunner (no network)."""
import json
import re

import numpy as np
import pytest
from click.testing import CliRunner

from rbench.graph import io
from rbench.cli import main


def run(*args, ok=True):
    r = CliRunner().invoke(main, list(args), catch_exceptions=False)
    if ok:
        assert r.exit_code == 0, r.output
    return r


@pytest.mark.parametrize("cmd", [[], ["datasets"], ["datasets", "list"], ["datasets", "info"],
                                 ["datasets", "fetch"], ["convert"], ["inject"]])
def test_help_everywhere(cmd):
    out = run(*cmd, "--help").output
    assert "Usage:" in out


def test_inject_help_states_the_ratio_definition():
    out = " ".join(run("inject", "--help").output.split())
    assert "n_out = round(R*L/(1-R))" in out and "0 <= R < 1" in out
    assert "default: random" in out and "metres" in out and "degrees" in out


def test_datasets_list_and_info(data_dir):
    out = run("datasets", "list").output
    assert "INTEL-vertigo" in out and "sphere2500" in out
    rows = json.loads(run("datasets", "list", "--json").stdout)
    by = {r["name"]: r for r in rows}
    assert by["sphere2500"]["available"] in ("data-path", "gtsam")
    assert by["M3500"]["loops"] == 1954
    info = json.loads(run("datasets", "info", "sphere2500", "--json").stdout)
    assert (info["poses"], info["edges"], info["loop_closures"]) == (2500, 4949, 2450)
    assert info["meta"]["toro_dialect"] == "isam" and info["ground_truth"] is True
    text = run("datasets", "info", "w10000").output
    assert "toro" in text and "equiv" in text


def test_errors_are_one_line(tmp_path):
    r = run("datasets", "info", "INTEL", ok=False)
    assert r.exit_code == 1 and r.output.count("\n") == 1
    assert "did you mean INTEL-sesync" in r.output
    bad = tmp_path / "bad.g2o"
    bad.write_text("VERTEX_SE2 0 0 0 0\nVERTEX_SE2 0 1 0 0\n")
    r = run("datasets", "info", str(bad), ok=False)
    assert r.exit_code == 1 and f"{bad}:2: duplicate vertex id 0" in r.output


def test_convert_and_read_options(data_dir, tmp_path):
    out = tmp_path / "fr079.g2o"
    run("convert", "FR079-toro", str(out))
    a, b = io.load(out), io.load(data_dir / "FR079_P_toro.graph")
    assert np.array_equal(a.information, b.information)
    r = run("convert", str(data_dir / "FR079_P_toro.graph"), str(tmp_path / "x.g2o"),
            "--toro-dialect", "isam", ok=False)
    assert r.exit_code == 1 and "positive definite" in r.output
    r = run("convert", "FR079", str(tmp_path / "x.txt"), ok=False)
    assert "extension" in r.output


def test_inject_is_byte_identical_and_labelled(data_dir, tmp_path):
    a, b = tmp_path / "a.g2o", tmp_path / "b.g2o"
    for p in (a, b):
        run("inject", "INTEL-carlone", "--outliers", "0.5", "--seed", "7", "-o", str(p))
    assert a.read_bytes() == b.read_bytes()
    assert (tmp_path / "a.g2o.json").read_bytes() == (tmp_path / "b.g2o.json").read_bytes()
    side = json.loads((tmp_path / "a.g2o.json").read_text())
    g = io.load(a)
    assert side["n_outliers"] == g.n_outliers == 256        # R=0.5 doubles L = 256
    assert side["spec"]["ratio"] == 0.5 and side["spec"]["seed"] == 7
    flagged = np.flatnonzero(g.is_outlier)
    assert [o[0] for o in side["outliers"]] == flagged.tolist()
    run("inject", "INTEL-carlone", "--outliers", "0.5", "--seed", "8", "-o", str(b))
    assert a.read_bytes() != b.read_bytes()


def test_inject_bad_ratio_is_a_clear_error(tmp_path):
    r = run("inject", "manhattan2d-1k", "--outliers", "1.0", "-o", str(tmp_path / "x.g2o"),
            ok=False)
    assert r.exit_code == 1 and "rbench: error:" in r.output


def test_run_end_to_end_json():
    r = run("run", "--dataset", "synthetic:manhattan2d?n=300&seed=4", "--outliers", "0.3",
            "--seed", "1", "--json")
    rec = json.loads(r.stdout)
    assert rec["status"] == "converged" and rec["adapter"] == "numpy"
    assert rec["method"] == "gnc-tls" and rec["reference"] == "ground-truth"
    assert rec["outliers"] > 0 and rec["precision"] > 0.9 and rec["recall"] > 0.9
    assert rec["spec"]["outliers"]["ratio"] == 0.3
    assert rec["ate_trans_m"] < 1.0


def test_run_text_summary_and_unknown_adapter():
    out = run("run", "--dataset", "synthetic:manhattan2d?n=200&seed=4", "--method", "huber").output
    assert "status" in out and "ATE" in out
    r = run("run", "--adapter", "nope", ok=False)
    assert r.exit_code == 1 and "unknown adapter 'nope'" in r.output


def test_run_without_ground_truth_uses_the_clean_optimum(data_dir):
    rec = json.loads(run("run", "--dataset", "MITb", "--method", "l2", "--json").stdout)
    assert rec["reference"] == "clean-l2-optimum"
    # the run stops at rel. cost decrease 1e-6, the reference at 1e-12: MITb's optimum is
    # flat, the two differ by ~2 cm on a map hundreds of metres across
    assert rec["status"] == "converged" and rec["ate_trans_m"] < 0.1


def test_thresholds_prints_each_librarys_constructor():
    out = run("thresholds", "geman-mcclure", "--k", "1.5").output
    assert "gtsam.noiseModel.mEstimator.GemanMcClure(1.5)" in out
    assert "g2o.RobustKernelGemanMcClure(2.25)" in out           # δ = k², P1
    assert "params.setLossType(gtsam.GncLossType.GM)" in out
    assert "optimizer.setInlierCostThresholds(1.125)" in out
    out = run("thresholds", "arctan", "--k", "2").output
    assert "new ceres::ArctanLoss(4.0)" in out and out.count("unsupported") == 2
    d = json.loads(run("thresholds", "tls", "--prob", "0.99", "--dof", "3", "--json").stdout)
    assert d["threshold"] == pytest.approx(3.368214, rel=1e-6)
    assert {r["library"]: r["origin"] for r in d["libraries"]} == \
        {"gtsam": "native", "g2o": "native", "ceres": "rbench-written"}
    assert d["gnc"][0]["library_threshold"] == pytest.approx(0.5 * 3.368214 ** 2, rel=1e-6)
    r = run("thresholds", "hubr", ok=False)
    assert r.exit_code == 1 and "huber" in r.output


def test_methods_lists_availability_per_adapter():
    out = json.loads(run("methods", "--json").stdout)
    d = {n: r["adapters"] for n, r in out["methods"].items()}
    assert d["huber"]["numpy"] == "native" and d["huber"]["gtsam"] == "native"
    assert d["pseudo-huber"]["gtsam"].startswith("no: ") and "mEstimator" in d["pseudo-huber"]["gtsam"]
    # one name, one algorithm: GNC-TLS is GTSAM's GncOptimizer, native there, rbench's loop
    # (the same algorithm) elsewhere; a variant has its own name and GTSAM refuses it
    assert d["gnc-tls"] == {"gtsam": "native", "numpy": "outer-loop", "g2o": "outer-loop",
                            "ceres": "outer-loop"}
    assert "GncOptimizer" in out["methods"]["gnc-tls"]["algorithm"]
    assert "Yang" in out["methods"]["gnc-tls"]["source"]
    assert d["gnc-tls-restart"]["gtsam"].startswith("no: ") and \
        "GncLMOptimizer" in d["gnc-tls-restart"]["gtsam"]
    assert "restart schedule" in out["methods"]["gnc-tls-restart"]["algorithm"]
    assert out["presets"]["robust-start"] == {
        "method": "gnc-tls-fast-gate", "init": "robust-chordal", "fallback": "dcs",
        "about": out["presets"]["robust-start"]["about"]}
    table = run("methods").output
    assert table.splitlines()[0].split()[0] == "method" and "[1]" in table
    assert "robust-start = --method gnc-tls-fast-gate --init robust-chordal" in table
    assert "pcm+huber" not in table and "pcm+huber" in run("methods", "--pcm").output


def test_run_writes_outputs(tmp_path):
    out = run("run", "--method", "huber", "--outliers", "0.1", "--max-iterations", "5",
              "-o", str(tmp_path / "r")).output
    assert "wrote" in out
    names = {p.name for p in (tmp_path / "r").iterdir()}
    assert names == {"record.json", "trajectory.g2o", "trajectory.tum", "reference.tum",
                     "weights.csv", "iterations.csv"}
    rec = json.loads((tmp_path / "r" / "record.json").read_text())
    assert rec["method"] == "huber" and rec["reference"] == "ground-truth"


@pytest.mark.parametrize("args, match", [
    (["--method", "dcss"], "unknown method 'dcss'. Did you mean dcs"),
    (["--method", "dcs", "--adapter", "g2o"], "dcs is not supported by the g2o adapter"),
    (["--method", "barron"], "barron needs parameter.*alpha"),
    (["--method", "tolerant", "--threshold", "2"], "tolerant needs parameter.*beta"),
    (["--method", "tolerant", "--beta", "1"], "tolerant"),
    (["--timeout", "-1"], "timeout must be positive"),
    (["--max-iterations", "0"], "--max-iterations must be >= 1"),
    (["--threshold", "1", "--probability", "0.9"], "threshold or a probability, not both"),
    (["--reference", "nowhere.tum"], "--reference nowhere.tum: neither a file nor one of"),
])
def test_user_errors_exit_1_before_any_solve(args, match, monkeypatch):
    """A user's mistake is `rbench: error: ...` with exit status 1, never a failed run."""
    from rbench import api

    def no_solve(*a, **k):
        raise AssertionError("nothing may be solved on a user error")

    monkeypatch.setattr(api, "execute", no_solve)
    r = run("run", "--dataset", "synthetic:manhattan2d?n=50&seed=1", *args, ok=False)
    assert r.exit_code == 1, r.output
    assert r.output.startswith("rbench: error: ") and re.search(match, r.output), r.output


def test_every_kernel_parameter_has_an_option():
    out = run("run", "--dataset", "synthetic:manhattan2d?n=50&seed=1", "--method", "barron",
              "--alpha", "1", "--outliers", "0.1", "--json").output
    rec = json.loads(out)
    assert rec["spec"]["method"]["params"] == {"alpha": 1.0} and rec["status"] == "converged"
    out = run("run", "--dataset", "synthetic:manhattan2d?n=50&seed=1", "--method", "tolerant",
              "--threshold", "2", "--beta", "1", "--json").output
    assert json.loads(out)["spec"]["method"]["params"] == {"beta": 1.0}


def test_backend_timeout_is_a_recorded_run_with_exit_3():
    r = run("run", "--dataset", "synthetic:manhattan2d?n=2000&seed=1", "--outliers", "0.5",
            "--method", "gnc-tls", "--timeout", "0.01", "--json", ok=False)
    assert r.exit_code == 3, r.output
    rec = json.loads(r.stdout)
    assert rec["status"] == "timeout" and rec["solver_time_s"] is not None


def test_a_timed_out_run_prints_its_status_first_and_whose_ate():
    """Issue 23: a timeout's record opens with its status, and its ATE is that of the poses
    the back-end returned, not the answer's."""
    r = run("run", "--dataset", "synthetic:manhattan2d?n=2000&seed=1", "--outliers", "0.5",
            "--method", "gnc-tls", "--timeout", "0.01", ok=False)
    assert r.exit_code == 3, r.output
    lines = r.output.splitlines()
    assert lines[0].startswith("status timeout  iterations "), r.output
    assert lines[1].startswith("synthetic:manhattan2d?n=2000&seed=1: 2000 poses"), r.output
    assert any(x.startswith("ATE of the returned poses (timeout) ") for x in lines), r.output
    ok = run("run", "--dataset", "synthetic:manhattan2d?n=100&seed=1", "--method", "l2").stdout
    assert ok.splitlines()[1].startswith("status converged") and "\nATE " in ok, ok


@pytest.mark.parametrize("given", [("--outliers", "0.3"), ("--count", "40")])
def test_run_states_both_outlier_conventions(given):
    """``rbench run`` prints R = outliers / loop closures and the count n, whichever of the
    two was asked for (ratio papers and count papers line up with the same line)."""
    args = ("run", "--dataset", "synthetic:manhattan2d?n=200&seed=1", "--method", "l2",
            *given)
    rec = json.loads(run(*args, "--json").stdout)
    n, loops = rec["outliers"], rec["loop_closures"]
    assert rec["outlier_ratio"] == n / loops and (n == 40 if given[0] == "--count" else
                                                   abs(n / loops - 0.3) < 0.01)
    first = run(*args).stdout.splitlines()[0]      # progress (stderr) can come first
    assert f"{loops} loop closures, outliers R {n / loops:.3g} (n = {n}) |" in first


def test_unlabelled_file_prints_null_detection(tmp_path):
    from rbench.graph import registry

    path = tmp_path / "own.g2o"
    io.write(registry.load_dataset("synthetic:manhattan2d?n=100&seed=9").replace(name="x"),
             path)
    text = path.read_text().replace("VERTEX_SE2 0 4.0 4.0", "VERTEX_SE2 0 4.5 4.0", 1)
    path.write_text(text)                  # no longer the generator's content
    out = run("run", "--dataset", str(path), "--method", "cauchy").output
    assert "unlabelled" in out and "precision -  recall -  F1 -  (no labels)" in out
    assert "reference: none" in out and "ATE - m" in out
    rec = json.loads(run("run", "--dataset", str(path), "--method", "cauchy", "--json").stdout)
    assert rec["precision"] is None and rec["outliers"] is None and rec["ate_trans_m"] is None
    assert rec["outlier_ratio"] is None and rec["loop_closures"] > 0   # unknown, never 0
    r = run("run", "--dataset", str(path), "--reference", "ground-truth", ok=False)
    assert r.exit_code == 1 and "has no ground truth" in r.output
    # clean runs of labelled data: 0/0 is null too
    rec = json.loads(run("run", "--dataset", "synthetic:manhattan2d?n=100&seed=9", "--method",
                         "cauchy", "--json").output)
    assert rec["outliers"] == 0 and rec["outlier_ratio"] == 0.0 and rec["recall"] is None
    assert rec["precision"] is None or rec["precision"] == 0.0


def test_unsound_reference_warns(data_dir):
    r = run("run", "--dataset", "INTEL-carlone", "--method", "l2", "--max-iterations", "3")
    assert "rbench: warning: reference not sound" in r.output and "NOT SOUND" in r.output


def test_gtsam_gnc_writes_its_iteration_log(tmp_path):
    """GTSAM's GncLMOptimizer runs have an iterations.csv too: row 0 (the start) and every
    inner LM iteration, numbered on across the inner solves; damping and weights NaN."""
    import pandas as pd

    run("run", "--dataset", "synthetic:manhattan2d?n=60&seed=1", "--outliers", "0.2",
        "--method", "gnc-tls", "--adapter", "gtsam", "-o", str(tmp_path / "r"))
    log = pd.read_csv(tmp_path / "r" / "iterations.csv")
    rec = json.loads((tmp_path / "r" / "record.json").read_text())
    assert rec["adapter"] == "gtsam" and rec["iterations"] >= 1
    assert len(log) == rec["extra"]["inner_iterations"] + 1
    assert log["iteration"].tolist() == list(range(len(log)))
    assert np.isfinite(log["cost"]).all() and log["cost"].iloc[-1] < log["cost"].iloc[0]
    assert log["damping"].iloc[1:].isna().all() and log["weight_mean"].isna().all()
    assert (log["active_edges"] == rec["edges"]).all() and log["time_s"].is_monotonic_increasing

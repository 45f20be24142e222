"""The initial guess as a run axis: computed once by rbench.api and handed to the
adapter, recorded (strategy, time, initial ATE, gate fractions) through every door (API,
CLI, sweep config, report), and shown by ``rbench datasets info``."""
import dataclasses
import json

import numpy as np
import pytest
from click.testing import CliRunner

from rbench import api, sweep
from rbench.robust.methods import STRATEGIES
from rbench.solve.backend import Backend, BaseProblem
from rbench.solve.interface import (NATIVE, Availability, Capabilities, SolveOptions,
                                    SolveResult, Status, Support)
from rbench.cli import main
from rbench.errors import ConfigError
from rbench.init.strategies import InitSpec, initial_poses
from rbench.robust.methods import MethodSpec
from rbench.graph.outliers import OutlierSpec
from rbench.report import tables

DATASET = "synthetic:manhattan2d?n=150&seed=2"
SPEC = api.RunSpec(dataset=DATASET, outliers=OutlierSpec(ratio=0.3, seed=5),
                   method=MethodSpec.parse("cauchy"), options=SolveOptions(max_iterations=50))


class Probe(Backend):
    """An adapter that returns the poses and options it was handed (0 iterations)."""

    name = "probe"

    def available(self):
        return Availability(True)

    def capabilities(self):
        return Capabilities(strategies={s: Support(NATIVE) for s in STRATEGIES})

    def problem(self, job):
        self.got = (np.array(job.graph.poses), job.options)
        return _Echo(job)


class _Echo(BaseProblem):
    def __init__(self, job):
        self.job = job

    def native(self):
        x = np.array(self.job.graph.poses)
        return SolveResult(x, Status.CONVERGED, 0, 0.0, 0.0)


def _execute(spec):
    inst = api.build_instance(spec)
    from rbench.run import reference

    ref = reference.resolve(spec.reference, inst.graph, inst.clean, inst.source_dataset)
    probe = Probe()
    return inst, probe, api.execute(spec, probe, inst, ref).record


@pytest.mark.parametrize("init", ["file", "odometry", "spanning-tree",
                                  "ground-truth+noise?rot_deg=1&trans_m=0.05&seed=2"])
def test_the_adapter_starts_from_the_guess_and_the_record_says_so(init):
    spec = dataclasses.replace(SPEC, options=dataclasses.replace(SPEC.options, initial=init))
    inst, probe, rec = _execute(spec)
    want = initial_poses(inst.graph, init, True).poses
    poses, options = probe.got
    np.testing.assert_array_equal(poses, want)
    assert options.initial == "file"              # the adapter must not start again
    assert rec.init == InitSpec.parse(init).label
    assert rec.init_time_s >= 0 and rec.init_ate_trans_m >= 0
    # the probe returns the start: the initial ATE is the run's ATE
    assert rec.init_ate_trans_m == pytest.approx(rec.ate_trans_m, rel=1e-12)
    assert 0 <= rec.init_true_loops_over_gate <= 1 and 0 <= rec.init_outliers_over_gate <= 1


def test_the_guess_changes_the_result_and_is_part_of_the_identity():
    # (the generator's own vertices are chained odometry: a spanning tree over all edges
    # differs from them)
    tree = dataclasses.replace(SPEC, options=dataclasses.replace(SPEC.options,
                                                                 initial="spanning-tree"))
    a, b = api.run(SPEC).record, api.run(tree).record
    assert a.spec_hash != b.spec_hash
    assert (a.init, b.init) == ("file", "spanning-tree")
    assert a.init_ate_trans_m != b.init_ate_trans_m
    assert a.spec_hash == api.run(SPEC).record.spec_hash


def test_unlabelled_runs_have_null_gate_fractions(tmp_path):
    from rbench.graph import io, registry

    path = tmp_path / "g.g2o"
    io.write(registry.load_dataset(DATASET), path)
    rec = api.run(api.RunSpec(dataset=str(path), reference="none",
                              options=SolveOptions(initial="odometry"))).record
    assert rec.init == "odometry" and rec.init_time_s >= 0
    assert rec.init_true_loops_over_gate is None and rec.init_outliers_over_gate is None
    assert rec.init_ate_trans_m is None                    # no reference: null, not 0


def test_bad_guesses_are_config_errors():
    with pytest.raises(ConfigError, match="unknown initial guess 'nope'"):
        SolveOptions(initial="nope")
    with pytest.raises(ConfigError, match="unknown parameter 'edges'"):
        SolveOptions(initial="odometry?edges=all")
    with pytest.raises(ConfigError, match="no outlier labels"):
        from rbench.graph import registry

        initial_poses(registry.load_dataset(DATASET), "odometry?outliers=exclude", False)


def test_cli_init_and_its_old_name():
    r = CliRunner().invoke(main, ["run", "--dataset", DATASET, "--outliers", "0.3", "--seed",
                                  "5", "--init", "spanning-tree?edges=odometry", "--json"])
    assert r.exit_code == 0, r.output
    rec = json.loads(r.stdout)
    assert rec["init"] == "spanning-tree?edges=odometry"
    r = CliRunner().invoke(main, ["run", "--dataset", DATASET, "--initial", "ground-truth"])
    assert r.exit_code == 0 and "start ground-truth" in r.output, r.output
    r = CliRunner().invoke(main, ["run", "--dataset", DATASET, "--init", "chordl"])
    assert r.exit_code == 1 and "unknown initial guess 'chordl'" in r.output


def test_datasets_info_reports_the_difficulty():
    r = CliRunner().invoke(main, ["datasets", "info", DATASET, "--init", "odometry",
                                  "--outliers", "0.3", "--json"])
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)["difficulty"]
    want = api.difficulty(DATASET, "odometry", OutlierSpec(ratio=0.3, seed=0))
    assert d["init"] == "odometry" and d["reference"] == "ground-truth"
    for k in ("init_ate_trans_m", "init_true_loops_over_gate", "init_outliers_over_gate"):
        assert d[k] == want[k], k
    assert d["initial_ate_trans_m"] == d["init_ate_trans_m"]      # the old name, one release
    text = CliRunner().invoke(main, ["datasets", "info", DATASET]).output
    assert "start          file" in text and "of true loop closures" in text
    assert "ATE -" not in text and " m (vs ground-truth)" in text


SWEEP = '''
datasets = ["synthetic:manhattan2d?n=100&seed=1"]
init = ["file", "odometry", "spanning-tree?edges=odometry"]
[outliers]
ratio = [0.2]
[[methods]]
name = "cauchy"
[[exclude]]
init = "spanning-tree?edges=odometry"
method = "cauchy"
[[include]]
dataset = "synthetic:manhattan2d?n=100&seed=1"
method = "huber"
init = "ground-truth"
'''


def test_sweep_axis_exclude_and_include(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(SWEEP)
    s = sweep.load(str(p))
    got = sorted((r.method.label, r.options.initial) for r in s.runs)
    assert got == [("cauchy", "file"), ("cauchy", "odometry"), ("huber", "ground-truth")]
    p.write_text(SWEEP.replace('"odometry"', '"odometri"'))
    with pytest.raises(ConfigError, match="init = 'odometri'"):
        sweep.load(str(p))
    p.write_text(SWEEP + '[options]\ninitial = "file"\n')
    with pytest.raises(ConfigError, match="options.initial = 'file': give the initial guess "
                                          "once"):
        sweep.load(str(p))


def test_report_keeps_runs_from_different_starts_apart():
    recs = [api.run(dataclasses.replace(SPEC, options=dataclasses.replace(
        SPEC.options, initial=i))).record for i in ("file", "odometry")]
    assert tables.method_names(recs) == ["cauchy(init=file)", "cauchy(init=odometry)"]
    assert tables.method_names(recs[:1]) == ["cauchy"]
    frame = tables.runs_frame([(str(k), r) for k, r in enumerate(recs)])
    assert list(frame["init"]) == ["file", "odometry"]


SWEEP_INITS = '''
name = "inits"
datasets = ["synthetic:manhattan2d?n=150&seed=2", "synthetic:sphere3d?n_rings=4&poses_per_ring=8&seed=1"]
adapters = ["numpy", "g2o"]
init = ["robust-chordal", "lago", "file"]
seeds = [5]
[outliers]
ratio = [0.3]
[[methods]]
name = "cauchy"
[[methods]]
name = "gnc-tls"
'''


def test_a_sweep_computes_each_guess_once_and_matches_the_api(tmp_path):
    """Every run of one instance and start gets the very same guess (one computation: the
    same recorded time), its numbers equal a direct api.run's, and a start that cannot be
    computed (LAGO is 2D only) is a failed run that does not stop the sweep."""
    from rbench.store import Store

    p = tmp_path / "s.toml"
    p.write_text(SWEEP_INITS)
    s = sweep.load(str(p))
    store = Store(tmp_path / "r.sqlite")
    summary = sweep.run_sweep(s, store, jobs=2)
    recs = store.records(sweep="inits")
    assert len(recs) == len(s.runs) == 2 * 2 * 3 * 2
    lago3d = [r for r in recs if r.dim == 3 and r.init == "lago"]
    assert summary.failed == len(lago3d) == 4
    assert all(r.status == "failed" and "initial guess lago" in r.message for r in lago3d)
    ran = [r for r in recs if r not in lago3d]
    assert all(r.ok for r in ran)
    for dim in (2, 3):
        times = {r.init_time_s for r in ran
                 if r.dim == dim and r.init == "robust-chordal"}
        assert len(times) == 1 and times.pop() > 0
    spec = next(x for x in s.runs if x.options.initial == "robust-chordal"
                and x.method.label == "gnc-tls" and x.adapter == "numpy"
                and x.dataset.startswith("synthetic:sphere3d"))
    direct = api.run(spec).record
    stored = next(r for r in ran if r.spec_hash == direct.spec_hash)
    assert stored.init_ate_trans_m == direct.init_ate_trans_m
    assert stored.init_outliers_over_gate == direct.init_outliers_over_gate
    assert (stored.cost, stored.ate_trans_m) == (direct.cost, direct.ate_trans_m)

"""The guarded robust start (issue 27): the ``robust-start`` preset solves its method from
the robust chordal start and DCS from the file's own initial guess, and keeps the answer
DCS's objective scores lower (:func:`rbench.run.spec.guarded`); the record says which."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from rbench import api
from rbench.graph.outliers import OutlierSpec
from rbench.run import presets
from rbench.run import reference as reference_mod
from rbench.run.spec import (RunSpec, build_instance, clean_optimum, fallback_method, guarded,
                             objective, start)
from rbench.solve import driver
from rbench.solve.interface import get_adapter

DATASET = "synthetic:manhattan2d?n_poses=200&seed=2"
PRESET = presets.PRESETS["robust-start"]
OUTLIERS = OutlierSpec(ratio=0.3, seed=1)


@pytest.fixture(scope="module")
def inst():
    return build_instance(RunSpec(dataset=DATASET, outliers=OUTLIERS))


def _spec():
    return RunSpec(dataset=DATASET, outliers=OUTLIERS,
                   method=api.MethodSpec.parse(PRESET.method),
                   options=api.SolveOptions(initial=PRESET.init), preset=PRESET.name)


def test_the_answer_the_judge_scores_lower_is_kept(inst):
    """A first answer as good as the fallback's under the judge (here: the fallback's own
    answer) is kept -- ties go to the preset's own method; a first answer far off loses
    to the fallback, and the record's account says so: the kept branch's start fields,
    both objectives, the summed time."""
    ref = reference_mod.resolve("auto", inst.graph, inst.clean, inst.source_dataset)
    spec, numpy = _spec(), get_adapter("numpy")
    options = driver.resolve(numpy, spec.method, api.SolveOptions())
    judge = api.MethodSpec.parse("dcs")
    same = numpy.solve(inst.graph, judge, driver.resolve(numpy, judge, api.SolveOptions()))
    first = inst.graph.replace(poses=same.poses)
    res, g, fields, method, extra = guarded(numpy, inst, spec, PRESET,
                                            (same, first, {"init_time_s": 1.0}), ref, options)
    assert "fallback" not in extra, extra
    assert g is first and method == spec.method and extra["start"] == "robust-chordal"
    assert extra["guard_objective_init"] == pytest.approx(extra["guard_objective_file"],
                                                          rel=1e-9)
    assert res.solver_time_s > same.solver_time_s and res.iterations > same.iterations
    star = inst.graph.replace(poses=clean_optimum(inst.clean))
    at_star = numpy.solve(star, spec.method, options)
    rng = np.random.default_rng(0)
    far = inst.graph.replace(poses=star.poses + rng.normal(0.0, 3.0, star.poses.shape))
    bad = dataclasses.replace(at_star, poses=far.poses)
    res, g, fields, method, extra = guarded(numpy, inst, spec, PRESET,
                                            (bad, far, {"init_time_s": 1.0}), ref, options)
    assert extra["start"] == "file" and extra["fallback"] == "dcs" and method == judge
    assert extra["guard_objective_file"] < extra["guard_objective_init"]
    assert extra["guard_objective_init"] == pytest.approx(objective(far, judge, far.poses))
    assert fields["init_time_s"] == 1.0            # the robust start was computed anyway
    assert fields["init_ate_trans_m"] == start(inst, "file", ref.poses)[1]["init_ate_trans_m"]
    assert g.poses is inst.graph.poses


def test_the_fallback_runs_at_its_own_defaults():
    m = api.MethodSpec.parse(PRESET.method, probability=0.95, robustify="all")
    assert fallback_method(m, PRESET) == api.MethodSpec.parse("dcs", robustify="all")


def test_a_run_records_its_branch():
    rec = api.run(_spec()).record
    e = rec.extra
    assert rec.method == "robust-start" and e["guard_judge"] == "dcs"
    if e["start"] == "robust-chordal":
        assert e["gnc_mu0"] == "gate" and "fallback" not in e
        assert e["guard_objective_init"] <= e["guard_objective_file"] * (1 + 1e-6)
    else:
        assert e["start"] == "file" and e["fallback"] == "dcs" and "gnc_mu0" not in e
        assert e["guard_objective_file"] < e["guard_objective_init"]


def test_the_preset_is_unsupported_where_its_fallback_is():
    why = presets.refusal("robust-start", get_adapter("g2o"))
    assert why is not None and "dcs" in why
    assert presets.refusal("robust-start", get_adapter("numpy")) is None
    assert presets.refusal("gnc-tls", get_adapter("g2o")) is None


@pytest.mark.shared_data
@pytest.mark.parametrize("model, ratio", [("risam-close", 0.5), ("random", 0.5)])
def test_perceptual_aliasing_keeps_the_file_start(data_dir, model, ratio):
    """Issue 27's INTEL cases: close identity outliers at 50 % pull the robust chordal
    rotations (its start 10.6 m from X*, the file's 0.19 m; unguarded the preset ends
    10.2 m off), and at 50 % random outliers the gated GNC ends 0.2 m off where DCS from
    the file's start reaches X*.  Guarded, DCS's answer is kept: within 2 cm of X*."""
    rec = api.run(RunSpec(dataset="INTEL-sesync",
                          outliers=api.outlier_spec(model, ratio=ratio, seed=1),
                          method=api.MethodSpec.parse(PRESET.method),
                          options=api.SolveOptions(initial=PRESET.init),
                          preset=PRESET.name)).record
    assert rec.reference == "clean-l2-optimum"
    assert rec.extra["start"] == "file" and rec.extra["fallback"] == "dcs"
    assert rec.init_ate_trans_m < 0.5 and rec.ate_trans_m < 0.02


@pytest.mark.shared_data
def test_random_outliers_keep_the_robust_start(data_dir):
    """M3500 at 50 % random outliers: the robust branch reaches X* (1e-6 m) and DCS from
    the odometry does not score lower by more than the tolerance: the robust answer is
    kept."""
    rec = api.run(RunSpec(dataset="M3500", outliers=OutlierSpec(ratio=0.5, seed=1),
                          method=api.MethodSpec.parse(PRESET.method),
                          options=api.SolveOptions(initial=PRESET.init), preset=PRESET.name,
                          reference="clean-l2-optimum")).record
    assert rec.extra["start"] == "robust-chordal" and rec.ate_trans_m < 1e-4

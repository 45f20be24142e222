"""The guarded robust start (issue 27): the ``robust-start`` preset compares its robust
chordal start with the file's own initial guess under the method's TLS objective, starts
from the lower one, and gates the first GNC parameter only from its own start
(:func:`rbench.run.spec.guarded`); the record says which branch ran."""
from __future__ import annotations

import numpy as np
import pytest

from rbench import api
from rbench.graph import registry
from rbench.graph.outliers import OutlierSpec
from rbench.run import presets
from rbench.run import reference as reference_mod
from rbench.run.spec import (RunSpec, build_instance, clean_optimum, fallback_method, guarded,
                             objective, start)

DATASET = "synthetic:manhattan2d?n_poses=200&seed=2"
PRESET = presets.PRESETS["robust-start"]


@pytest.fixture(scope="module")
def inst():
    return build_instance(RunSpec(dataset=DATASET, outliers=OutlierSpec(ratio=0.3, seed=1)))


def _ref(inst):
    return reference_mod.resolve("auto", inst.graph, inst.clean, inst.source_dataset)


def test_the_lower_objective_start_wins(inst):
    """Started at the clean optimum X* the robust start keeps its gated method; started at
    poses far worse than the file's (the odometry), the file's guess and the fallback
    method run instead, and the choice is recorded.  (The ground truth itself scores
    worse than the odometry here: the TLS objective caps each loop closure's term, and
    the truth leaves every odometry edge its noise.)"""
    ref, spec = _ref(inst), RunSpec(dataset=DATASET, method=api.MethodSpec.parse(PRESET.method),
                                    options=api.SolveOptions(initial=PRESET.init),
                                    preset=PRESET.name)
    truth = registry.load_dataset(DATASET).ground_truth
    good = inst.graph.replace(poses=clean_optimum(inst.clean))
    g, fields, method, extra = guarded(inst, spec, PRESET, good, {"init_time_s": 1.0}, ref)
    assert g is good and method == spec.method and method.gnc_mu0 == "gate"
    assert extra["start"] == "robust-chordal"
    assert extra["guard_objective_init"] < extra["guard_objective_file"]
    rng = np.random.default_rng(0)
    bad = inst.graph.replace(poses=truth + rng.normal(0.0, 5.0, truth.shape))
    g, fields, method, extra = guarded(inst, spec, PRESET, bad, {"init_time_s": 1.0}, ref)
    assert g is inst.graph and extra["start"] == "file"
    assert extra["guard_objective_file"] < extra["guard_objective_init"]
    assert method == api.MethodSpec.parse(PRESET.fallback) == api.MethodSpec.parse("dcs")
    assert fields["init_time_s"] == 1.0            # the robust start was computed anyway
    assert fields["init_ate_trans_m"] == start(inst, "file", ref.poses)[1]["init_ate_trans_m"]
    assert objective(inst.graph, spec.method, inst.graph.poses) == extra["guard_objective_file"]


def test_the_fallback_runs_at_its_own_defaults():
    m = api.MethodSpec.parse(PRESET.method, probability=0.95, robustify="all")
    f = fallback_method(m, PRESET)
    assert f == api.MethodSpec.parse("dcs", robustify="all")


def test_a_run_records_its_branch():
    rec = api.run(RunSpec(dataset=DATASET, outliers=OutlierSpec(ratio=0.3, seed=1),
                          method=api.MethodSpec.parse(PRESET.method),
                          options=api.SolveOptions(initial=PRESET.init),
                          preset=PRESET.name)).record
    e = rec.extra
    assert e["start"] in ("robust-chordal", "file") and rec.method == "robust-start"
    if e["start"] == "robust-chordal":
        assert e["gnc_mu0"] == "gate" and "fallback" not in e
    else:
        assert e["fallback"] == "dcs" and "gnc_mu0" not in e
    lower = min(e["guard_objective_init"], e["guard_objective_file"])
    assert lower == (e["guard_objective_init"] if e["start"] == "robust-chordal"
                     else e["guard_objective_file"])


@pytest.mark.shared_data
def test_perceptual_aliasing_keeps_the_file_start(data_dir):
    """Issue 27's INTEL case: close identity outliers at 50 % pull the robust chordal
    rotations (its start 10.6 m from X*, the file's 0.19 m); unguarded, the preset ended
    10.2 m off.  Guarded, the file's start wins the TLS comparison and DCS runs from it:
    within 1 cm of X* (GNC-TLS from that start ends 0.2-1.1 m off, where the TLS
    objective itself prefers its answer to X*)."""
    rec = api.run(RunSpec(dataset="INTEL-sesync",
                          outliers=api.outlier_spec("risam-close", ratio=0.5, seed=0),
                          method=api.MethodSpec.parse(PRESET.method),
                          options=api.SolveOptions(initial=PRESET.init),
                          preset=PRESET.name)).record
    assert rec.extra["start"] == "file" and rec.extra["fallback"] == "dcs"
    assert rec.init_ate_trans_m < 0.5 and rec.ate_trans_m < 0.01


def test_the_preset_is_unsupported_where_its_fallback_is():
    from rbench.solve.interface import get_adapter

    why = presets.refusal("robust-start", get_adapter("g2o"))
    assert why is not None and "dcs" in why
    assert presets.refusal("robust-start", get_adapter("numpy")) is None
    assert presets.refusal("gnc-tls", get_adapter("g2o")) is None


@pytest.mark.shared_data
@pytest.mark.parametrize("seed", [0, 1])
def test_random_outliers_keep_the_robust_start(data_dir, seed):
    """M3500 at 50 % random outliers: robust-chordal's start scores far lower under TLS
    than the odometry (11172 against 18511 at seed 0), so the recipe runs and reaches X*
    -- where DCS from the odometry ends 1.35 m off at seed 0 (and DCS's own objective
    would prefer that answer: it cannot be the judge)."""
    rec = api.run(RunSpec(dataset="M3500", outliers=OutlierSpec(ratio=0.5, seed=seed),
                          method=api.MethodSpec.parse(PRESET.method),
                          options=api.SolveOptions(initial=PRESET.init), preset=PRESET.name,
                          reference="clean-l2-optimum")).record
    assert rec.extra["start"] == "robust-chordal" and "fallback" not in rec.extra
    assert rec.ate_trans_m < 1e-4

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
    assert lower == (e["guard_objective_init"] if e["guard_start"] == "robust-chordal"
                     else e["guard_objective_file"])
    if e["guard_start"] == "robust-chordal":        # the answer guard judged the answer
        assert e["answer"] in ("preset", "fallback") and e["answer_against"] == "dcs"
        assert (e["start"] == "file") == (e["answer"] == "fallback")
        wins = presets.fallback_wins((e["answer_strain_preset"], e["answer_kept_preset"]),
                                     (e["answer_strain_fallback"], e["answer_kept_fallback"]))
        assert wins == (e["answer"] == "fallback")


def test_the_answer_guard_rule():
    """presets.fallback_wins: the fallback's answer only when the preset's strains the
    known inliers clearly more (over JUDGE_STRAIN_FACTOR) and the fallback keeps nearly as
    many loop closures (JUDGE_KEEP_SHARE); scale-free."""
    f, k = presets.JUDGE_STRAIN_FACTOR, presets.JUDGE_KEEP_SHARE
    assert presets.fallback_wins((23.7, 786), (19.3, 785))          # bent by one outlier
    assert not presets.fallback_wins((19.32, 785), (19.31, 785))     # the same answer
    assert not presets.fallback_wins((76.7, 1955), (72.7, 1846))     # dropped true LCs
    assert not presets.fallback_wins((f * 10.0, 100), (10.0, 100))   # not clearly more
    assert presets.fallback_wins((f * 10.0 + 1e-9, 100), (10.0, int(np.ceil(k * 100))))
    assert presets.fallback_wins((1e6 * 23.7, 786), (1e6 * 19.3, 785))   # any scale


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
@pytest.mark.parametrize("model,ratio", [("random", 0.5), ("risam-close", 0.1)])
def test_an_answer_bent_by_accepted_outliers_gives_way_to_dcs(data_dir, model, ratio):
    """INTEL-sesync, seed 1: the robust start wins the start guard, yet the recipe's answer
    is bent by outliers it accepted (0.2 m off X* at 50 % random, 1.1 m with close identity
    outliers at 10 %), and strains the odometry more than DCS's answer from the file's
    start, which keeps as many loop closures: the answer guard keeps DCS's (0.012 and
    0.0005 m off)."""
    rec = api.run(RunSpec(dataset="INTEL-sesync",
                          outliers=api.outlier_spec(model, ratio=ratio, seed=1),
                          method=api.MethodSpec.parse(PRESET.method),
                          options=api.SolveOptions(initial=PRESET.init), preset=PRESET.name,
                          reference="clean-l2-optimum")).record
    e = rec.extra
    assert e["guard_start"] == "robust-chordal" and e["answer"] == "fallback"
    assert e["start"] == "file" and e["fallback"] == "dcs"
    assert e["answer_strain_preset"] > presets.JUDGE_STRAIN_FACTOR * e["answer_strain_fallback"]
    assert rec.ate_trans_m < 0.02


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
    assert rec.extra["answer"] == "preset"          # X*: the odometry fits it best
    assert rec.ate_trans_m < 1e-4

"""The guarded robust start (issue 27): the ``robust-start`` preset compares its robust
chordal start with the file's own initial guess under the method's TLS objective, starts
from the lower one, and gates the first GNC parameter only from its own start
(:func:`rbench.run.guard.start_guard`), then weighs its answer against DCS's (and, in
doubt, GNC-TLS's) from the file's guess (:func:`rbench.run.presets.choose`); the record
says which branch ran."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from rbench import api
from rbench.graph import registry
from rbench.graph.outliers import OutlierSpec
from rbench.run import presets
from rbench.run import reference as reference_mod
from rbench.run.guard import branch_method, start_guard
from rbench.run.objective import objective
from rbench.run.spec import RunSpec, build_instance, clean_optimum, start


def guarded(inst, spec, preset, graph, init_fields, ref):
    return start_guard(spec, preset, graph, init_fields, inst.graph,
                       lambda: start(inst, "file", ref.poses))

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


def test_the_known_inliers_fit(inst):
    """known_inlier_fit at X* and at X* with one pose moved: the odometry edges touching
    it leave the chi2(0.99) gate (x^2 counted by hand from the graph's own residuals), the
    strain rises, and api.answer_fit is the same measure."""
    from rbench.numerics import chi2
    from rbench.run.objective import known_inlier_fit

    g, method = inst.graph, api.MethodSpec.parse("gnc-tls")
    xstar = clean_optimum(inst.clean)
    robust = method.robust_mask(g)
    gate = chi2.ppf(0.99, g.tangent_dim)
    at = known_inlier_fit(g, method, xstar)
    x2 = g.mahalanobis_sq(xstar)
    assert at.known == int((~robust).sum()) and at.gate == pytest.approx(gate)
    assert at.strain == pytest.approx(x2[~robust].sum()) and at.outside == 0
    assert at.kept == int((x2[robust] <= gate).sum()) and at.largest < gate
    moved = xstar.copy()
    moved[100, :2] += 5.0                   # 5 m off: its two odometry edges leave the gate
    off = known_inlier_fit(g, method, moved)
    x2m = g.mahalanobis_sq(moved)
    assert off.outside == int((x2m[~robust] > gate).sum()) >= 2
    assert off.strain > at.strain and off.largest > gate
    assert api.answer_fit(g, moved) == off


def test_the_fallback_runs_at_its_own_defaults():
    m = api.MethodSpec.parse(PRESET.method, probability=0.95, robustify="all")
    assert branch_method(m, PRESET.fallback) == api.MethodSpec.parse("dcs", robustify="all")
    assert branch_method(m, PRESET.second_opinion) == api.MethodSpec.parse("gnc-tls",
                                                                          robustify="all")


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
        assert e["fallback"] == {"fallback": "dcs", "second": "gnc-tls"}[e["answer"]]
    lower = min(e["guard_objective_init"], e["guard_objective_file"])
    assert lower == (e["guard_objective_init"] if e["guard_start"] == "robust-chordal"
                     else e["guard_objective_file"])
    weighed = [r for r in ("preset", "fallback", "second") if f"answer_strain_{r}" in e]
    assert e["answer"] in weighed and e["answer_against"] == "dcs"
    assert ("preset" in weighed) == (e["guard_start"] == "robust-chordal")
    assert (e["start"] == "file") == (e["answer"] != "preset")
    answers = [presets.Answer(e[f"answer_strain_{r}"], e[f"answer_kept_{r}"],
                              e[f"answer_objective_{r}"], e[f"answer_outside_{r}"])
               for r in weighed]
    assert weighed[presets.choose(answers)] == e["answer"]
    doubt = e["guard_start"] == "file" or presets.choose(answers[:2]) != 0 \
        or presets.doubts(answers[0], answers[1])
    assert ("answer_second" in e) == doubt          # the second opinion only in doubt


def test_the_answer_guard_rule():
    """presets.choose: of two answers keeping nearly as many loop closures, one that
    strains the known inliers over JUDGE_STRAIN_FACTOR times more gives way; of two
    keeping clearly different numbers, the one with the higher objective; the earliest
    left wins; scale-free.  The pairs are measured ones (BENCHMARKS.md "Guarded robust
    start")."""
    A, choose, bent = presets.Answer, presets.choose, presets.bent
    f, k = presets.JUDGE_STRAIN_FACTOR, presets.JUDGE_KEEP_SHARE
    # INTEL 50 % random: the recipe's answer accepted an outlier; TLS prefers it anyway
    assert choose([A(23.7, 786, 4472.5), A(19.3, 785, 4475.4)]) == 1
    # M3500 50 % random, seed 0: the recipe's X* against DCS's answer, which accepted an
    # outlier and bent the odometry 0.75 % -- at a lower TLS objective
    assert choose([A(75.14, 1954, 11152.9), A(75.70, 1955, 11147.8)]) == 0
    # the same answer twice: the preset's
    assert choose([A(19.32, 785, 4475.4), A(19.31, 785, 4475.4)]) == 0
    # M3500 80 % random: DCS dropped true loop closures, the recipe's answer is X*
    assert choose([A(76.7, 1955, 44400.7), A(72.7, 1846, 45014.5)]) == 0
    # CSAIL close-mixed 50 %: 30x the strain, a few loop closures more, a higher objective
    assert choose([A(436.1, 136, 932.6), A(11.41, 126, 756.5)]) == 1
    # CSAIL close-groups 50 %: DCS kept 51 loop closures, GNC-TLS 128 (X*)
    assert choose([A(9.42, 51, 1171.0), A(17.27, 128, 746.3)]) == 1
    # INTEL close 50 %: GNC-TLS took one outlier (4 % more strain) at a lower objective
    assert choose([A(19.31, 785, 4475.36), A(20.08, 786, 4470.12)]) == 0
    # INTEL 80 % random, seed 2: the recipe's answer accepted one outlier (0.175 m off X*)
    # and strains the odometry 2.0 % more than DCS's (0.017 m off)
    assert choose([A(19.7041, 786, 17828.5), A(19.3201, 785, 17833.9)]) == 1
    # CSAIL close-groups 10 %, seed 0: the recipe's answer accepted five outliers and beats
    # DCS's (31 loop closures kept) on the objective; it pushes 11 odometry edges outside
    # the gate where DCS's pushes none, so the guard is in doubt and asks GNC-TLS, whose
    # answer (X*, none outside) beats both
    recipe, dcs, gnc = (A(282.433, 133, 209.668, 11), A(1.77622, 31, 631.549, 0),
                        A(17.2669, 128, 99.6895, 0))
    assert choose([recipe, dcs]) == 0 and presets.doubts(recipe, dcs)
    assert choose([recipe, dcs, gnc]) == 2
    # README's walkthrough (manhattan2d-1k, 50 %): the recipe's X* against DCS's answer,
    # which dropped 317 true loop closures: no doubt.  Were GNC-TLS asked, its answer (8
    # outliers accepted) would win by every measure the guard has -- why the strain of an
    # answer far apart in what it keeps is no reason to doubt
    assert choose([A(848.982, 456, 3301.73), A(92.4791, 139, 4601.62)]) == 0
    assert not presets.doubts(A(848.982, 456, 3301.73), A(92.4791, 139, 4601.62))
    assert choose([A(848.982, 456, 3301.73), A(92.4791, 139, 4601.62),
                   A(805.79, 448, 3295.11)]) == 2
    # the doubt from known inliers outside the gate: only where the fallback has none
    assert presets.doubts(A(1.0, 10, 1.0, 1), A(1.0, 10, 1.0, 0))
    assert not presets.doubts(A(1.0, 10, 1.0, 20), A(1.0, 10, 1.0, 3))      # torus3D-like
    assert not presets.doubts(A(1.0, 10, 1.0, 0), A(1.0, 10, 1.0, 0))
    assert choose([A(1.0, 10, 1.0, 5), A(1.0, 10, 1.0, 0)]) == 0    # no rule of choose
    assert not bent(A(f * 10.0, 100), A(10.0, 100))                 # not clearly more
    assert bent(A(f * 10.0 + 1e-9, 100), A(10.0, int(np.ceil(k * 100))))
    assert not bent(A(f * 10.0 + 1e-9, 100), A(10.0, int(np.ceil(k * 100)) - 1))
    assert choose([A(1e6 * 23.7, 786, 1.0), A(1e6 * 19.3, 785, 2.0)]) == 1   # any scale
    assert choose([A(1.0, 10, None), A(1.0, 50, 5.0)]) == 0     # no objective: no verdict
    assert choose([A(2.0, 10, 1.0), A(1.0, 10, 2.0), A(1.5, 10, 1.5)]) == 1   # least strain
    assert choose([A(1.0, 100, 3.0), A(1.0, 50, 2.0), A(1.0, 25, 1.0)]) == 2
    with pytest.raises(ValueError):
        choose([])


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


def test_the_preset_is_unsupported_where_a_branch_is():
    from rbench.solve.interface import get_adapter

    why = presets.refusal("robust-start", get_adapter("g2o"))
    assert why is not None and "dcs" in why
    no_gnc = dataclasses.replace(PRESET, fallback="l2", second_opinion="dcs")
    presets.PRESETS["test-no-gnc"] = no_gnc
    try:
        why = presets.refusal("test-no-gnc", get_adapter("g2o"))
        assert why is not None and "second opinion dcs" in why
    finally:
        del presets.PRESETS["test-no-gnc"]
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
    assert e["guard_start"] == "robust-chordal" and e["answer"] in ("fallback", "second")
    assert e["start"] == "file" and e["fallback"] in ("dcs", "gnc-tls")
    assert e["answer_strain_preset"] > presets.JUDGE_STRAIN_FACTOR * e["answer_strain_fallback"]
    assert rec.ate_trans_m < 0.02


@pytest.mark.shared_data
def test_a_bent_answer_that_keeps_more_is_doubted(data_dir):
    """CSAIL with grouped close identity outliers at 10 %, seed 0: the recipe's answer
    accepted a group of five (1.14 m off X*) and keeps 133 loop closures against DCS's 31,
    at a lower objective -- but pushes odometry edges outside the gate, where DCS's pushes
    none.  In doubt, the guard asks GNC-TLS from the file's start, which reaches X* at a
    lower objective still, and keeps its answer."""
    rec = api.run(RunSpec(dataset="CSAIL",
                          outliers=api.outlier_spec("risam-close-groups", ratio=0.1, seed=0),
                          method=api.MethodSpec.parse(PRESET.method),
                          options=api.SolveOptions(initial=PRESET.init), preset=PRESET.name,
                          reference="clean-l2-optimum")).record
    e = rec.extra
    assert e["guard_start"] == "robust-chordal"
    assert e["answer_outside_preset"] > 0 and e["answer_outside_fallback"] == 0
    assert e["answer_kept_preset"] > e["answer_kept_fallback"]
    assert e["answer"] == "second" and e["fallback"] == "gnc-tls"
    assert rec.ate_trans_m < 1e-3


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

"""GNC's first control parameter (``MethodSpec.gnc_mu0``, :func:`rbench.robust.gnc.start_mu`): the
paper's rule over every robustified edge ("all"), or over those the initial guess accepts
("gate", issue 14: GNC that keeps what a robust initialization knows)."""
import numpy as np
import pytest

from rbench import api
from rbench.robust import gnc
from rbench.graph import metrics
from rbench.run import reference
from rbench.solve.interface import SolveOptions, Status, get_adapter
from rbench.errors import ConfigError
from rbench.robust.gnc import Inner
from rbench.graph.generators import manhattan_2d
from rbench.solve.interface import discover
from rbench.robust.methods import MethodSpec
from rbench.graph.outliers import OutlierSpec, inject

CBAR2 = 9.21   # chi2_2(0.99)


def test_all_is_the_papers_rule():
    x2 = np.array([0.5, 3.0, 8.0, 400.0])
    assert gnc.start_mu("tls", x2, CBAR2, "all") == gnc.initial_mu("tls", x2, CBAR2)
    assert gnc.start_mu("geman-mcclure", x2, CBAR2) == gnc.initial_mu("geman-mcclure", x2, CBAR2)


def test_gate_uses_only_the_edges_inside_the_threshold():
    x2 = np.array([0.5, 3.0, 8.0, 400.0, 1e6])
    mu = gnc.start_mu("tls", x2, CBAR2, "gate")
    assert mu == pytest.approx(CBAR2 / (2 * 8.0 - CBAR2))         # the largest accepted edge
    assert mu >= 1.0
    w = gnc.weights("tls", x2, mu, CBAR2)
    assert np.all(w[:3] > 0.5) and np.all(w[3:] == 0.0)              # far outside: weight 0
    assert gnc.weights("tls", x2, gnc.start_mu("tls", x2, CBAR2, "all"), CBAR2)[-1] > 0
    gm = gnc.start_mu("geman-mcclure", x2, CBAR2, "gate")
    assert gm == pytest.approx(max(1.0, 2 * 8.0 / CBAR2)) and gm <= 2.0


def test_gate_without_an_accepted_edge_above_half_the_threshold_is_a_hard_gate():
    x2 = np.array([0.1, 1.0, 50.0])
    assert gnc.start_mu("tls", x2, CBAR2, "gate") == 1.0 / gnc.MU_MIN
    assert gnc.start_mu("tls", np.array([50.0, 80.0]), CBAR2, "gate") == 1.0 / gnc.MU_MIN
    assert gnc.start_mu("geman-mcclure", np.array([50.0]), CBAR2, "gate") == 1.0
    assert gnc.start_mu("tls", np.array([]), CBAR2, "gate") is None      # nothing robustified


@pytest.mark.parametrize("schedule", ["restart", "warm", "fast"])
def test_first_inner_solve_gets_the_gated_weights(schedule):
    """The outer loop hands the adapter's first inner solve weight 0 on every edge far
    outside the threshold at the guess with "gate", and positive weights with "all"."""
    x2_start = np.array([0.0, 0.5, 7.0, 300.0, 900.0])
    robust = np.array([False, True, True, True, True])
    seen = []

    def solve(x_from, w, cap):
        seen.append(np.array(w))
        return Inner(poses=x_from, status=Status.CONVERGED, iterations=1)

    for mode in ("gate", "all"):
        seen.clear()
        m = MethodSpec.parse("gnc-tls", gnc_schedule=schedule, gnc_mu0=mode, gnc_max_outer=3)
        gnc.run("tls", CBAR2, robust, np.zeros((1, 3)), solve, lambda X: x2_start, m)
        first = seen[0]
        assert first[0] == 1.0
        if mode == "gate":
            assert np.all(first[3:] == 0.0) and np.all(first[1:3] > 0.5), first
        else:
            assert np.all(first[1:] > 0.0), first


def test_spec_validation_and_run_key():
    gate = MethodSpec.parse("gnc-tls", gnc_schedule="restart", gnc_mu0="gate")
    assert gate == MethodSpec.parse("gnc-tls-restart-gate") and gate.label == "gnc-tls-restart-gate"
    assert gate.to_dict()["gnc_mu0"] == "gate"
    assert MethodSpec.from_dict(gate.to_dict()) == gate
    assert "gnc_mu0" not in MethodSpec.parse("gnc-tls").to_dict()     # old run keys kept
    with pytest.raises(ConfigError, match="gnc_mu0 must be one of"):
        MethodSpec.parse("gnc-tls", gnc_mu0="guess")
    with pytest.raises(ConfigError, match="'gtsam' schedule"):
        MethodSpec.parse("gnc-tls", gnc_mu0="gate")       # the reference schedule's own mu0
    with pytest.raises(ConfigError, match="gnc-tls-fast-gate' is gnc-tls with"):
        MethodSpec.parse("gnc-tls-fast-gate", gnc_mu0="all")


def test_gtsam_says_why_it_cannot():
    gate = MethodSpec.parse("gnc-tls-restart-gate")
    adapters = discover()
    reason = adapters["gtsam"].obj.supports(gate)
    assert isinstance(reason, str) and "initializeMu" in reason
    assert adapters["g2o"].obj.supports(gate) is True
    assert adapters["gtsam"].obj.supports(MethodSpec.parse("gnc-tls")) is True


def test_gate_from_a_good_guess_finds_the_clean_inlier_set():
    g = inject(manhattan_2d(n_poses=200, seed=3), OutlierSpec(ratio=0.5, seed=3))
    clean = reference.l2_optimum(g.edge_subset(~g.is_outlier))
    r = get_adapter("numpy").solve(g.replace(poses=clean.poses),
                                   MethodSpec.parse("gnc-tls-restart-gate"), SolveOptions())
    d = metrics.detection(g.is_outlier, r.weights, mask=g.loop_mask)
    assert (d.precision, d.recall) == (1.0, 1.0)
    assert metrics.ate(2, r.poses, clean.poses).trans_rmse_m < 1e-3


@pytest.mark.shared_data
@pytest.mark.parametrize("ratio", [0.1, 0.5])
def test_m3500_from_robust_chordal_reaches_the_clean_inlier_set(data_dir, ratio):
    """Issue 14's target through the API: GNC-TLS from the robust initialization, with the
    gated first parameter, classifies every loop closure of M3500 correctly."""
    p = api.preset("robust-start")
    spec = api.RunSpec(dataset="M3500", outliers=OutlierSpec(ratio=ratio, seed=1),
                       method=MethodSpec.parse(p.method), adapter="numpy",
                       options=SolveOptions(initial=p.init), preset=p.name)
    rec = api.run(spec).record
    assert rec.status == "converged" and rec.method == "robust-start"
    assert rec.spec["method"]["gnc_schedule"] == "fast" and rec.init == "robust-chordal"
    assert (rec.precision, rec.recall) == (1.0, 1.0)
    assert rec.init_true_loops_over_gate == 0.0


def test_sweep_axis_and_report_labels(tmp_path):
    from rbench import sweep
    from rbench.report import tables

    p = tmp_path / "s.toml"
    p.write_text('datasets = ["synthetic:manhattan2d?n=60&seed=1"]\ninit = ["ground-truth"]\n'
                 '[outliers]\nratio = [0.3]\n'
                 '[[methods]]\nname = "gnc-tls"\ngnc_schedule = "restart"\n'
                 'gnc_mu0 = ["all", "gate"]\n')
    runs = sweep.load(str(p)).runs
    assert sorted(r.method.gnc_mu0 for r in runs) == ["all", "gate"]
    recs = [api.run(r).record for r in runs]
    names = tables.method_names(recs)
    assert sorted(names) == ["gnc-tls-restart", "gnc-tls-restart-gate"]  # each its own name


@pytest.mark.parametrize("lib", ["g2o", "ceres"])
def test_other_libraries_take_the_gated_start_too(lib):
    """g2o and Ceres run rbench.robust.gnc.run, so gnc_mu0 reaches them: the same inlier set as
    the NumPy engine's from the same start."""
    from rbench.solve.interface import discover

    found = discover()
    if lib not in found or found[lib].obj is None or not found[lib].obj.available().ok:
        pytest.fail(f"{lib} not available")
    g = inject(manhattan_2d(n_poses=100, seed=1), OutlierSpec(ratio=0.5, seed=1))
    g = g.replace(poses=reference.l2_optimum(g.edge_subset(~g.is_outlier)).poses)
    m = MethodSpec.parse("gnc-tls-restart-gate")
    ours, theirs = (get_adapter(a).solve(g, m, SolveOptions()) for a in ("numpy", lib))
    assert theirs.status.value == "converged", theirs.message
    np.testing.assert_array_equal(theirs.weights > 0.5, ours.weights > 0.5)
    np.testing.assert_array_equal(ours.weights > 0.5, ~g.is_outlier)

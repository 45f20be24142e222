"""NumPy engine behaviour: robust kernels, GNC, pruning of zero-weight edges, stopping."""
import numpy as np
import pytest

from adapters.numpy_irls.adapter import NumpyAdapter
from rbench.graph import metrics, registry
from rbench.solve.interface import SolveOptions, Status
from rbench.robust.kernels import KERNELS
from rbench.robust.methods import MethodSpec
from rbench.graph.outliers import OutlierSpec, inject


@pytest.fixture(scope="module")
def small():
    """A 2D grid world with exact ground truth and 30 % outliers (fast)."""
    g = registry.load_dataset("synthetic:manhattan2d?n=400&seed=1")
    return inject(g, OutlierSpec(ratio=0.3, seed=2))


def detection(graph, w):
    d = metrics.detection(graph.is_outlier, w, mask=graph.loop_mask)
    return d.precision, d.recall


def ate(graph, poses):
    return metrics.ate(graph.dim, poses, graph.ground_truth).trans_rmse_m


@pytest.mark.parametrize("kernel", sorted(k for k in KERNELS if k not in ("tolerant", "barron")))
@pytest.mark.parametrize("algorithm", ["lm", "gn"])
def test_every_kernel_runs_and_lowers_its_cost(small, kernel, algorithm):
    m = MethodSpec(kernel, probability=0.99) if kernel == "tls" else MethodSpec(kernel)
    r = NumpyAdapter().solve(small, m, SolveOptions(algorithm=algorithm, max_iterations=30))
    assert r.status in (Status.CONVERGED, Status.MAX_ITERATIONS, Status.DIVERGED), r.message
    assert r.weights.shape == (small.n_edges,)
    costs = [rec.cost for rec in r.log]
    if algorithm == "lm":
        assert all(b <= a for a, b in zip(costs, costs[1:]))   # LM only accepts descent
    assert r.cost <= costs[0]


def test_barron_and_tolerant_run(small):
    for m in (MethodSpec("barron", params=(("alpha", -2.0),)),
              MethodSpec("tolerant", threshold=2.0, params=(("beta", 0.5),))):
        r = NumpyAdapter().solve(small, m, SolveOptions(max_iterations=10))
        assert np.isfinite(r.cost)


def test_l2_is_ruined_and_gnc_tls_is_not(small):
    l2 = NumpyAdapter().solve(small, MethodSpec("l2"), SolveOptions())
    clean = registry.load_dataset("synthetic:manhattan2d?n=400&seed=1")
    ref = NumpyAdapter().solve(clean, MethodSpec("l2"), SolveOptions())
    gnc = NumpyAdapter().solve(small, MethodSpec.parse("gnc-tls"), SolveOptions())
    assert gnc.status is Status.CONVERGED, gnc.message
    p, rec = detection(small, gnc.weights)
    assert p > 0.95 and rec > 0.95
    assert np.all(gnc.weights[~small.loop_mask] == 1.0)      # odometry: known inliers
    e_l2, e_gnc, e_ref = ate(small, l2.poses), ate(small, gnc.poses), ate(clean, ref.poses)
    assert e_l2 > 10 * e_ref
    assert e_gnc < 1.5 * e_ref + 1e-3
    assert set(np.unique(gnc.weights)) <= {0.0, 1.0}


def test_gnc_gm_detects_outliers(small):
    """GM's final weights are not binary: inliers with large residuals fall below 0.5
    (w < 0.5 once x^2 > 0.41 cbar^2), so precision is lower than TLS's."""
    r = NumpyAdapter().solve(small, MethodSpec.parse("gnc-gm"), SolveOptions())
    p, rec = detection(small, r.weights)
    assert p > 0.85 and rec > 0.95
    assert r.extra["gnc_mu_final"] == 1.0


def test_zero_weight_edges_leave_the_normal_equations(small):
    """TLS outliers get weight 0 and drop out of H's pattern."""
    from adapters.numpy_irls.solver import Problem, least_squares
    from adapters.numpy_irls.adapter import _fixed_weigh
    prob = Problem.from_graph(small)
    w = np.ones(small.n_edges)
    full = prob.pattern(w > 0)
    w[small.is_outlier] = 0.0
    pruned = prob.pattern(w > 0)
    assert pruned.nnz < full.nnz and pruned.edges.size == small.n_edges - small.n_outliers
    r = least_squares(prob, small.poses, _fixed_weigh(w), SolveOptions())
    assert r.status is Status.CONVERGED


def test_gnc_gtsam_schedule_matches_gtsam_weights(small):
    """Like for like: with GTSAM's schedule the NumPy GNC-TLS reaches GTSAM's inlier set."""
    from adapters.gtsam_backend.solve import solve_gnc
    c = MethodSpec.parse("gnc-tls", gnc_schedule="gtsam")
    ours = NumpyAdapter().solve(small, c, SolveOptions())
    cbar = c.make_kernel(3).threshold
    ref = solve_gnc(small, SolveOptions(), loss="TLS", barc_sq=cbar ** 2 / 2)
    agree = np.mean((ours.weights > 0.5) == (ref.weights > 0.5))
    assert agree > 0.99, agree


@pytest.mark.parametrize("schedule", ["restart", "warm"])
def test_other_gnc_schedules_run(small, schedule):
    r = NumpyAdapter().solve(small, MethodSpec.parse("gnc-tls", gnc_schedule=schedule),
                             SolveOptions())
    assert r.status is Status.CONVERGED
    p, rec = detection(small, r.weights)
    assert rec > 0.95

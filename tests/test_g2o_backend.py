"""The g2o adapter (``--adapter g2o``): discovery, the problem it builds, clean and robust
solves against the NumPy engine, GNC through the shared outer loop, status and errors.

Tolerances against NumPy, clean L2, measured at relative cost tolerance 1e-12:

* Same objective (NumPy with ``residual="g2o"``, g2o's chart and information): costs equal
  to 1e-15 relative; poses 6e-7 m (manhattan2d-1k, LM), 1.5e-8 (GN); 1.9e-6 m
  (sphere3d-2500, LM), 2.4e-9 (GN).  Bounds: cost 1e-12, poses 1e-5 m.  (At the default
  tolerance 1e-6 g2o's LM stops in a cost-flat direction: 1.1e-3 m away on manhattan2d-1k
  at 4e-10 relative cost, hence 1e-12 here.)
* rbench's Log residual (NumPy's default): the two residuals agree to first order and the
  information is converted exactly at zero error, so the optima differ through the
  higher-order terms only: manhattan2d-1k 4.9e-6 m / 1.1e-6 rad, sphere3d-2500 9.0e-5 m /
  7.1e-6 rad.  Bounds: 4x those.  Each optimum is the better one in its own convention.
"""
import dataclasses
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("g2opy")

from adapters.g2o_backend import graph as G  # noqa: E402
from adapters.g2o_backend.adapter import INSTALL_HINT, G2oAdapter  # noqa: E402
from rbench.numerics import lie
from rbench.graph import metrics, registry  # noqa: E402
from rbench.solve.interface import SolveOptions, Status, get_adapter  # noqa: E402
from rbench.errors import ConfigError  # noqa: E402
from rbench.graph.io.parametrization import from_tangent  # noqa: E402
from rbench.robust.methods import MethodSpec  # noqa: E402
from rbench.graph.model import PoseGraph  # noqa: E402
from rbench.graph.outliers import OutlierSpec, inject  # noqa: E402



@pytest.fixture(scope="module")
def m2d():
    return registry.load_dataset("manhattan2d-1k")


@pytest.fixture(scope="module")
def s3d():
    return registry.load_dataset("sphere3d-2500")


@pytest.fixture(scope="module")
def small3d():
    return registry.load_dataset("synthetic:sphere3d?n_rings=10&poses_per_ring=10&seed=0")


def pose_diff(dim, a, b):
    """Max translation (m) and rotation (rad) difference between two pose sets."""
    if dim == 2:
        return (np.abs(np.linalg.norm(a[:, :2] - b[:, :2], axis=1)).max(),
                np.abs(lie.wrap_angle(a[:, 2] - b[:, 2])).max())
    dq = lie.quat_multiply(lie.quat_conjugate(b[:, 3:]), a[:, 3:])
    return (np.linalg.norm(a[:, :3] - b[:, :3], axis=1).max(),
            np.linalg.norm(lie.so3_log_quat(dq), axis=1).max())


def g2o_cost(graph, poses):
    """½ chi2 in g2o's residual convention (no kernel)."""
    info = from_tangent(graph.information, graph.dim, "g2o")
    return 0.5 * float(np.sum(G.x2(graph, info, poses)))


# ----------------------------------------------------------------------------- discovery
def test_loading_the_entry_point_does_not_import_g2o():
    code = ("import sys; from rbench.solve.interface import discover; d = discover(); "
            "assert d['g2o'].obj is not None; print('g2opy' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "False"


def test_unavailable_without_g2opy(monkeypatch):
    monkeypatch.setitem(sys.modules, "g2opy", None)      # makes `import g2opy` fail
    av = G2oAdapter().available()
    assert not av.ok and av.reason == INSTALL_HINT


# ----------------------------------------------------------------------------- the problem
@pytest.mark.parametrize("name", ["manhattan2d-1k", "small3d"])
def test_vectorised_x2_is_g2os_edge_chi2(name, m2d, small3d):
    g = m2d if name == "manhattan2d-1k" else small3d
    g = inject(g, OutlierSpec(ratio=0.2, seed=3))
    gt = g.ground_truth.copy()
    if g.dim == 3:
        gt[:, 3:] = lie.quat_normalize(gt[:, 3:])
    np.testing.assert_allclose(G.get_poses(G.build(g, gt)), gt, rtol=0, atol=1e-15)
    rng = np.random.default_rng(0)
    d = rng.normal(scale=0.05, size=(g.n_poses, g.tangent_dim))
    P = lie.compose(g.dim, g.ground_truth, lie.exp(g.dim, d))
    gg = G.build(g, P)
    theirs = G.edge_chi2(gg)
    ours = G.x2(g, gg.information, P)
    np.testing.assert_allclose(ours, theirs, rtol=1e-10, atol=1e-12 * theirs.max())


def test_gauge_vertex_does_not_move(m2d):
    r = G2oAdapter().solve(m2d, MethodSpec("l2"), SolveOptions())
    np.testing.assert_array_equal(r.poses[0], m2d.poses[0])


def test_prior_edges_are_refused():
    g = PoseGraph.build(2, [0, 1], np.zeros((2, 3)), [0, 0], [1, 0],
                        np.zeros((2, 3)), np.stack([np.eye(3)] * 2))
    with pytest.raises(ConfigError, match="prior"):
        G2oAdapter().solve(g, MethodSpec("l2"), SolveOptions())


# ----------------------------------------------------------------------------- clean L2
def _check_clean(g, algorithm, bounds):
    opts = SolveOptions(algorithm=algorithm, rel_cost_tol=1e-12, max_iterations=200)
    r = G2oAdapter().solve(g, MethodSpec("l2"), opts)
    assert r.status is Status.CONVERGED, r.message
    assert r.extra["residual"] == "g2o"
    np.testing.assert_array_equal(r.weights, 1.0)
    assert r.cost == pytest.approx(g2o_cost(g, r.poses), rel=1e-12)   # ½ g2o's chi2
    assert r.solver_time_s > 0 and len(r.log) == r.iterations
    numpy = get_adapter("numpy")
    # the same objective: NumPy in g2o's residual convention
    same = numpy.solve(g, MethodSpec("l2"), SolveOptions(algorithm="gn", rel_cost_tol=1e-14,
                                                         max_iterations=50, residual="g2o"))
    assert r.cost == pytest.approx(same.cost, rel=1e-12)
    assert pose_diff(g.dim, r.poses, same.poses)[0] < 1e-5
    # rbench's Log residual: a slightly different optimum
    log = numpy.solve(g, MethodSpec("l2"), SolveOptions(algorithm="gn", rel_cost_tol=1e-14,
                                                        max_iterations=50))
    dt, dr = pose_diff(g.dim, r.poses, log.poses)
    assert dt < bounds[0] and dr < bounds[1], (dt, dr)
    assert r.cost <= g2o_cost(g, log.poses) * (1 + 1e-12)
    assert log.cost <= 0.5 * g.mahalanobis_sq(r.poses).sum() * (1 + 1e-12)


@pytest.mark.parametrize("algorithm", ["lm", "gn"])
def test_clean_l2_2d_matches_numpy(m2d, algorithm):
    _check_clean(m2d, algorithm, (2e-5, 5e-6))


def test_clean_l2_3d_matches_numpy(s3d):
    """GN: 6 iterations, ~2 s (g2o's Eigen Cholesky takes ~0.35 s per sphere iteration)."""
    _check_clean(s3d, "gn", (4e-4, 3e-5))


@pytest.mark.slow
def test_clean_l2_3d_lm_matches_numpy(s3d):
    """LM: 22 iterations, ~9 s."""
    _check_clean(s3d, "lm", (4e-4, 3e-5))


def test_default_tolerance_converges(m2d):
    r = G2oAdapter().solve(m2d, MethodSpec("l2"), SolveOptions())
    assert r.status is Status.CONVERGED and "relative chi2" in r.message
    costs = [rec.cost for rec in r.log]
    assert all(b <= a for a, b in zip(costs, costs[1:]))      # LM only accepts descent
    assert r.extra["initial_cost"] > costs[0] >= r.cost


# ----------------------------------------------------------------------------- robust
@pytest.fixture(scope="module")
def corrupted(m2d):
    return inject(m2d, OutlierSpec(ratio=0.1, seed=1))


def robust_cost(graph, kernel, robust, x2):
    """½ Σ ρ(x²) with the canonical kernel on the robust edges, ½x² elsewhere."""
    return 0.5 * (float(np.sum(kernel.rho(x2[robust])[0])) + float(np.sum(x2[~robust])))


def test_huber_on_corrupted_instance(corrupted):
    """Huber (k = 1.345) at 10 % outliers, from the ground truth.

    g2o's robust chi2 is the canonical Huber cost of its residuals on exactly the loop
    closures (g2o applied the mapped kernel where it should), the reported weights are the
    canonical weights there, the result is a local minimum of that cost, and it is NumPy's
    minimum of the same objective (``residual="g2o"``): measured cost 3.4e-13 relative,
    poses 2.0e-5 m, weights 1e-6 apart.  Against NumPy's default Log residual the poses
    are 12.9 m apart: outliers have large residuals, where the two conventions differ at
    first order, so the robust optima are different points."""
    g = corrupted
    m = MethodSpec("huber")
    opts = SolveOptions(initial="ground-truth", rel_cost_tol=1e-12, max_iterations=300)
    r = G2oAdapter().solve(g, m, opts)
    assert r.status is Status.CONVERGED, r.message
    rob = g.loop_mask
    k = m.make_kernel(g.tangent_dim)
    info = from_tangent(g.information, g.dim, "g2o")
    cost = lambda P: robust_cost(g, k, rob, G.x2(g, info, P))  # noqa: E731
    x2 = G.x2(g, info, r.poses)
    assert r.cost == pytest.approx(cost(r.poses), rel=1e-12)
    np.testing.assert_array_equal(r.weights[rob], k.weight(np.sqrt(x2[rob])))
    np.testing.assert_array_equal(r.weights[~rob], 1.0)
    assert r.extra["library_call"] == "g2o.RobustKernelHuber(1.345)"
    # a local minimum: no random perturbation of the free poses lowers the cost
    rng = np.random.default_rng(1)
    for _ in range(10):
        d = rng.normal(size=(g.n_poses, g.tangent_dim))
        d[0] = 0.0
        for eps in (1e-3, 1e-5):
            P = lie.compose(g.dim, r.poses, lie.exp(g.dim, eps * d))
            assert cost(P) >= r.cost * (1 - 1e-12)
    # NumPy's minimum of the same objective
    ref = get_adapter("numpy").solve(g, m, dataclasses.replace(opts, residual="g2o"))
    assert r.cost == pytest.approx(ref.cost, rel=1e-11)
    dt, dr = pose_diff(g.dim, r.poses, ref.poses)
    assert dt < 2e-4 and dr < 2e-5, (dt, dr)
    np.testing.assert_allclose(r.weights, ref.weights, rtol=0, atol=1e-4)


def test_robustify_all_puts_the_kernel_on_every_edge(corrupted):
    """(Not run to convergence: with Huber on the odometry too, an outlier edge settles on
    the theta = ±pi seam of the residual, a concave kink where g2o's LM stops 4e-8 above a
    lower neighbour, and NumPy's IRLS needs > 300 iterations.)"""
    g = corrupted
    m = MethodSpec("cauchy", threshold=1.2, robustify="all")
    r = G2oAdapter().solve(g, m, SolveOptions(max_iterations=5))
    k = m.make_kernel(g.tangent_dim)
    x2 = G.x2(g, from_tangent(g.information, g.dim, "g2o"), r.poses)
    rob = np.ones(g.n_edges, bool)
    assert r.cost == pytest.approx(robust_cost(g, k, rob, x2), rel=1e-12)
    np.testing.assert_array_equal(r.weights, k.weight(np.sqrt(x2)))
    assert np.all(r.weights[~g.loop_mask] < 1.0)


def test_cauchy_is_better_than_l2_under_outliers(corrupted):
    g = corrupted
    l2 = G2oAdapter().solve(g, MethodSpec("l2"), SolveOptions())
    cau = G2oAdapter().solve(g, MethodSpec("cauchy"), SolveOptions())
    ate = lambda r: metrics.ate(g.dim, r.poses, g.ground_truth).trans_rmse_m  # noqa: E731
    assert ate(cau) < 0.2 * ate(l2)


# ----------------------------------------------------------------------------- GNC
@pytest.fixture(scope="module")
def half(m2d):
    return inject(m2d, OutlierSpec(ratio=0.5, seed=1))


def test_gnc_tls_at_50_percent_finds_numpys_inlier_set(half):
    """The restart variant with Gauss-Newton inner solves (see the adapter docstring: with
    g2o's LM, whose initial damping 1e-5·max diag(H) g2opy cannot change, 3 inner
    iterations lag the weights; 19 of 912 loop closures differ here, none with 10)."""
    g = half
    m, opts = MethodSpec.parse("gnc-tls-restart"), SolveOptions(algorithm="gn")
    r = G2oAdapter().solve(g, m, opts)
    ref = get_adapter("numpy").solve(g, m, opts)
    assert r.status is Status.CONVERGED, r.message
    d = metrics.detection(g.is_outlier, r.weights, mask=g.loop_mask)
    dn = metrics.detection(g.is_outlier, ref.weights, mask=g.loop_mask)
    assert (d.precision, d.recall) == (dn.precision, dn.recall)
    np.testing.assert_array_equal(r.weights, ref.weights)        # TLS: binary, identical
    assert d.precision > 0.95 and d.recall > 0.95
    np.testing.assert_array_equal(r.weights[~g.loop_mask], 1.0)  # odometry: known inliers
    assert r.cost == pytest.approx(0.5 * np.sum(r.weights * G.x2(
        g, from_tangent(g.information, g.dim, "g2o"), r.poses)), rel=1e-12)


def test_gnc_gm_runs_to_mu_one(small3d):
    g = inject(small3d, OutlierSpec(ratio=0.3, seed=2))
    # LM: the reference schedule starts with a plain least-squares solve of the corrupted
    # graph, on which g2o's Gauss-Newton fails (its linear solve; measured)
    r = G2oAdapter().solve(g, MethodSpec.parse("gnc-gm"), SolveOptions())
    assert r.extra["gnc_mu_final"] == 1.0
    d = metrics.detection(g.is_outlier, r.weights, mask=g.loop_mask)
    assert d.recall > 0.95


# ----------------------------------------------------------------------------- status
def test_residual_option_is_recorded(m2d):
    """g2o minimises its own residual: unset, the option resolves to it (what a record
    stores); rbench's Log residual, which g2o cannot run, is refused, never run as g2o's."""
    from rbench.solve import driver

    for residual in (None, "g2o"):
        r = G2oAdapter().solve(m2d, MethodSpec("l2"),
                               SolveOptions(residual=residual, max_iterations=1))
        assert r.extra["residual"] == "g2o"
    assert driver.resolve(G2oAdapter(), MethodSpec("l2"), SolveOptions()).residual == "g2o"
    with pytest.raises(ConfigError, match="g2o minimises its own residual"):
        G2oAdapter().solve(m2d, MethodSpec("l2"), SolveOptions(residual="log"))
    for field, value in (("step_tol", 1e-12), ("linear_solver", "scipy")):
        with pytest.raises(ConfigError, match=f"g2o has no {field}"):
            G2oAdapter().solve(m2d, MethodSpec("l2"), SolveOptions(**{field: value}))

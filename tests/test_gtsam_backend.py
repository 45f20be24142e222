"""The GTSAM back-end: the built problem is rbench's problem, LM converges and holds the
gauge, GNC finds injected outliers.

(a) Convention checks: per-factor and total ``graph.error`` of the built GTSAM graph equal
    rbench's ½ rᵀΩr on random graphs with full SPD information (this pins the Pose3
    information permutation, the residual Log(Z⁻¹ Xi⁻¹ Xj) and the ½ convention) and on
    M3500 / sphere2500 at their initial poses.
(b) LM (and GN) on clean INTEL-sesync, M3500, sphere2500 converge; the gauge keeps pose 0.
(c) GNC-TLS / GM on a small corrupted graph recover the outliers.
"""
import numpy as np
import pytest

import gtsam  # noqa: E402  (a core dependency: missing is a failure, not a skip)

from adapters.gtsam_backend.graph import build, poses_from_values, rbench_cost  # noqa: E402
from adapters.gtsam_backend import graph as G  # noqa: E402
from adapters.gtsam_backend.solve import solve_gnc, solve_least_squares  # noqa: E402
from rbench.graph import generators, outliers, registry
from rbench.numerics import lie  # noqa: E402
from rbench.solve.interface import SolveOptions, Status  # noqa: E402
from rbench.errors import ConfigError  # noqa: E402
from rbench.graph.model import EdgeKind, PoseGraph  # noqa: E402


# ----------------------------------------------------------------------------- helpers
def random_graph(dim: int, seed: int, n: int = 12, m: int = 40, n_priors: int = 2) -> PoseGraph:
    """Random poses (non-unit quaternions in 3D), random measurements (any rotation angle),
    random full SPD information, a few prior edges (i == j)."""
    rng = np.random.default_rng(seed)
    d = lie.tangent_size(dim)
    if dim == 2:
        P = np.c_[rng.normal(size=(n, 2)) * 3, rng.uniform(-np.pi, np.pi, n)]
        Z = np.c_[rng.normal(size=(m, 2)), rng.uniform(-np.pi, np.pi, m)]
    else:
        q = rng.normal(size=(n, 4)) * rng.uniform(0.5, 2.0, size=(n, 1))
        P = np.c_[rng.normal(size=(n, 3)) * 3, q]
        Z = np.c_[rng.normal(size=(m, 3)), lie.quat_normalize(rng.normal(size=(m, 4)))]
    A = rng.normal(size=(m, d, d)) * rng.uniform(0.1, 10.0, size=(m, 1, 1))
    info = A @ np.swapaxes(A, 1, 2) + 0.1 * np.eye(d)
    ei = rng.integers(0, n, m)
    ej = (ei + rng.integers(1, n, m)) % n
    ej[:n_priors] = ei[:n_priors]
    return PoseGraph.build(dim, np.arange(n), P, ei, ej, Z, info, name=f"random{dim}d")


def pose_dev(dim, a, b) -> float:
    """Largest |Log(a^-1 b)| component (m, rad)."""
    return float(np.abs(lie.log(dim, lie.between(dim, a, b))).max())


def factor_errors(fg, values, slots):
    return np.array([fg.at(int(s)).error(values) for s in slots])


def split_counts(weights, is_outlier):
    rejected = weights < 0.5
    tp = np.count_nonzero(rejected & is_outlier)
    precision = tp / max(np.count_nonzero(rejected), 1)
    recall = tp / max(np.count_nonzero(is_outlier), 1)
    return precision, recall


# ----------------------------------------------------------------------------- (a) conventions
def check_errors_match(g, poses):
    """Per-factor and total GTSAM error == rbench's ½ rᵀΩr at ``poses``, to 1e-10 relative.

    Residual rotations within 1e-2 rad of pi are compared to 1e-6 only: there GTSAM's
    Pose3 log map and rbench's differ by up to ~4e-9 relative (measured; the rotation
    vectors agree, the difference is in the coupled translation part)."""
    fg, values, info = build(g, gauge="none", poses=poses)
    assert fg.size() == g.n_edges and info["gauge_slots"].size == 0
    per_edge = factor_errors(fg, values, info["edge_slots"])
    ours = 0.5 * g.mahalanobis_sq(poses)
    r = g.residuals(poses)
    angle = np.abs(r[:, 2]) if g.dim == 2 else np.linalg.norm(r[:, 3:], axis=1)
    near_pi = np.pi - angle < 1e-2
    np.testing.assert_allclose(per_edge[~near_pi], ours[~near_pi], rtol=1e-10, atol=0)
    np.testing.assert_allclose(per_edge[near_pi], ours[near_pi], rtol=1e-6, atol=0)
    away = np.sum(ours[~near_pi])
    assert abs(np.sum(per_edge[~near_pi]) - away) <= 1e-10 * away
    cost = rbench_cost(g, poses)
    assert abs(fg.error(values) - cost) <= (1e-10 if not near_pi.any() else 1e-8) * cost
    return fg, values, info


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("seed", range(4))
def test_error_equals_rbench_cost_on_random_graphs(dim, seed):
    g = random_graph(dim, seed)
    assert np.count_nonzero(g.kind == EdgeKind.PRIOR) == 2
    _, _, info = check_errors_match(g, g.poses)
    np.testing.assert_array_equal(info["edge_slots"], np.arange(g.n_edges))
    # at other poses too; the values round-trip (up to quaternion sign and scale)
    other = random_graph(dim, seed + 100).poses
    _, values, _ = check_errors_match(g, other)
    assert pose_dev(dim, poses_from_values(values, dim, g.n_poses), other) < 1e-12


def test_pose3_information_must_be_permuted():
    """Without the [3,4,5,0,1,2] permutation the errors would differ: the check is sharp."""
    g = random_graph(3, 7)
    _, values, _ = build(g, gauge="none")
    wrong = gtsam.NonlinearFactorGraph()
    for e in range(g.n_edges):
        if g.edge_i[e] == g.edge_j[e]:
            continue
        Z = G._pose3(g.measurements[e])
        noise = gtsam.noiseModel.Gaussian.Information(g.information[e])
        wrong.add(gtsam.BetweenFactorPose3(int(g.edge_i[e]), int(g.edge_j[e]), Z, noise))
    keep = g.edge_i != g.edge_j
    right = 0.5 * np.sum(g.mahalanobis_sq()[keep])
    assert abs(wrong.error(values) - right) > 1e-3 * right


def test_poses_round_trip_and_gtsam_information():
    g = random_graph(3, 3)
    values = G.initial_values(g)
    back = poses_from_values(values, 3, g.n_poses)
    np.testing.assert_allclose(back[:, :3], g.poses[:, :3], rtol=0, atol=1e-12)
    np.testing.assert_allclose(back[:, 3:], lie.quat_normalize(g.poses[:, 3:]), atol=1e-12)
    I = np.arange(36.0).reshape(6, 6)
    Ig = G.gtsam_information(3, I)
    assert Ig[0, 0] == I[3, 3] and Ig[0, 3] == I[3, 0] and Ig[3, 3] == I[0, 0]
    np.testing.assert_array_equal(G.gtsam_information(2, I[:3, :3]), I[:3, :3])


def test_gauge_and_robust_bookkeeping():
    # a graph with prior edges is anchored: no automatic gauge
    assert G.gauge_vertices(random_graph(2, 1)).size == 0
    assert G.gauge_vertices(random_graph(2, 1, n_priors=0)).tolist() == [0]
    clean = generators.manhattan_2d(n_poses=30, seed=0)
    for gauge in ("equality", "prior", "constrained"):
        fg, values, info = build(clean, gauge=gauge)
        assert fg.size() == clean.n_edges + 1
        np.testing.assert_array_equal(info["gauge_slots"], [clean.n_edges])
        assert info["gauge_vertices"].tolist() == [0]
        assert fg.at(clean.n_edges).error(values) == 0.0
    fixed = clean.replace(fixed=np.array([3, 5]))
    _, _, info = build(fixed)
    assert info["gauge_vertices"].tolist() == [3, 5]
    assert info["gauge_slots"].tolist() == [clean.n_edges, clean.n_edges + 1]
    huber = gtsam.noiseModel.mEstimator.Huber.Create(1.0)
    fg, _, info = build(clean, robust=(huber, None))
    np.testing.assert_array_equal(info["robust_mask"], clean.loop_mask)
    e = int(np.flatnonzero(clean.loop_mask)[0])
    assert isinstance(fg.at(e).noiseModel(), gtsam.noiseModel.Robust)
    o = int(np.flatnonzero(clean.odometry_mask)[0])
    assert not isinstance(fg.at(o).noiseModel(), gtsam.noiseModel.Robust)
    with pytest.raises(ConfigError):
        build(clean, gauge="bogus")


@pytest.mark.parametrize("name", ["M3500", "sphere2500"])
def test_error_equals_rbench_cost_on_real_graphs(name, data_dir):
    g = registry.load_dataset(name)
    fg, values, info = build(g, gauge="none")
    cost = rbench_cost(g, g.poses)
    assert abs(fg.error(values) - cost) <= 1e-10 * cost
    per_edge = factor_errors(fg, values, info["edge_slots"])
    np.testing.assert_allclose(per_edge, 0.5 * g.mahalanobis_sq(), rtol=1e-9, atol=1e-12)
    # the default gauge factor adds nothing at the initial poses
    fg_g, values_g, _ = build(g)
    assert fg_g.error(values_g) == pytest.approx(fg.error(values), rel=1e-15)


# ----------------------------------------------------------------------------- (b) LM / GN
@pytest.mark.parametrize("name, drop", [("INTEL-sesync", 1e-1), ("M3500", 1e-4),
                                        ("sphere2500", 1e-3)])
def test_lm_converges_and_holds_the_gauge(name, drop, data_dir):
    """INTEL-sesync's initial poses are already good (cost 277 -> 22.5); M3500 1.3e6 -> 69;
    sphere2500 1.3e7 -> 7322."""
    g = registry.load_dataset(name)
    r = solve_least_squares(g, SolveOptions(algorithm="lm"))
    assert r.status == Status.CONVERGED, r.message
    assert 1 <= r.iterations < 100
    assert r.cost < drop * r.extra["initial_cost"]
    assert r.extra["rbench_cost"] == pytest.approx(r.cost, rel=1e-12)
    assert pose_dev(g.dim, g.poses[:1], r.poses[:1]) < 1e-9
    assert r.solver_time_s > 0
    # the log: iteration 0 is the initial cost, costs never increase (LM), last = cost
    costs = [rec.cost for rec in r.log]
    assert len(r.log) == r.iterations + 1 and r.log[0].iteration == 0
    assert costs[0] == pytest.approx(r.extra["initial_cost"])
    assert costs[-1] == pytest.approx(r.cost, rel=1e-12)
    assert all(b <= a for a, b in zip(costs, costs[1:]))


def test_prior_gauge_reaches_the_equality_optimum(data_dir):
    """The default gauge (PriorFactor, sigma 1e-8) lands on the exactly-fixed optimum."""
    g = registry.load_dataset("M3500")
    opts = SolveOptions(rel_cost_tol=1e-12)
    eq = solve_least_squares(g, opts, gauge="equality")
    pr = solve_least_squares(g, opts, gauge="prior")
    assert pose_dev(2, g.poses[:1], eq.poses[:1]) == 0.0
    assert pose_dev(2, g.poses[:1], pr.poses[:1]) < 1e-9
    assert pr.extra["rbench_cost"] == pytest.approx(eq.extra["rbench_cost"], rel=1e-10)
    assert pose_dev(2, eq.poses, pr.poses) < 1e-4


def test_gauss_newton_and_options():
    g = generators.manhattan_2d(n_poses=300, seed=2)
    gn = solve_least_squares(g, SolveOptions(algorithm="gn"))
    lm = solve_least_squares(g, SolveOptions(algorithm="lm"))
    assert gn.status == lm.status == Status.CONVERGED
    assert gn.cost == pytest.approx(lm.cost, rel=1e-6)
    assert all(rec.damping == 0.0 for rec in gn.log)
    one = solve_least_squares(g, SolveOptions(max_iterations=1))
    assert one.status == Status.MAX_ITERATIONS and one.iterations == 1
    gt = solve_least_squares(g, SolveOptions(initial="ground-truth"))
    assert gt.status == Status.CONVERGED
    assert gt.cost == pytest.approx(lm.cost, rel=1e-6)
    with pytest.raises(ConfigError):
        solve_least_squares(g, SolveOptions(residual="g2o"))


def test_lm_that_cannot_step_is_failed_not_converged(data_dir):
    """INTEL-carlone (raw initial values): GTSAM finds every linear system indeterminate,
    LM never moves and GTSAM's own test says "converged"; the adapter says FAILED.  GN
    raises, which becomes FAILED as well."""
    g = registry.load_dataset("INTEL-carlone")
    lm = solve_least_squares(g, SolveOptions(algorithm="lm"))
    assert lm.status == Status.FAILED and lm.iterations == 0, lm.message
    np.testing.assert_allclose(lm.poses, g.poses, atol=1e-12)
    gn = solve_least_squares(g, SolveOptions(algorithm="gn"))
    assert gn.status == Status.FAILED and "Indeterminate" in gn.message


def test_robust_lm_downweights_outliers():
    g = outliers.inject(generators.manhattan_2d(n_poses=300, seed=0),
                        outliers.OutlierSpec(ratio=0.2, seed=3))
    cauchy = gtsam.noiseModel.mEstimator.Cauchy.Create(1.0)
    r = solve_least_squares(g, SolveOptions(), robust=(cauchy, None))
    plain = solve_least_squares(g, SolveOptions())
    clean = g.replace(**{f: getattr(g, f)[~g.is_outlier] for f in
                         ("edge_i", "edge_j", "measurements", "information", "kind",
                          "is_outlier")})
    assert rbench_cost(clean, r.poses) < rbench_cost(clean, plain.poses)
    assert np.isnan(r.log[-1].weight_mean)


# ----------------------------------------------------------------------------- (c) GNC
@pytest.fixture(scope="module")
def corrupted():
    base = generators.manhattan_2d(n_poses=200, seed=0)
    return outliers.inject(base, outliers.OutlierSpec(ratio=0.3, seed=1))


def test_gnc_tls_finds_the_outliers(corrupted):
    g = corrupted
    assert g.n_outliers >= 20
    r = solve_gnc(g, SolveOptions(), loss="TLS")
    assert r.status == Status.CONVERGED
    assert r.weights.shape == (g.n_edges,)
    precision, recall = split_counts(r.weights, g.is_outlier)
    assert precision > 0.9 and recall > 0.9, (precision, recall)
    np.testing.assert_array_equal(r.weights[g.odometry_mask], 1.0)   # known inliers
    assert np.all((r.weights < 1e-3) | (r.weights > 1 - 1e-3))        # TLS ends binary
    assert pose_dev(2, g.poses[:1], r.poses[:1]) < 1e-9
    assert r.iterations >= 1 and r.extra["inner_iterations"] >= r.iterations
    assert r.extra["barc_sq"] == pytest.approx(5.6724, abs=1e-3)     # 0.5 chi2(0.99, 3)


def test_gnc_gm_and_thresholds(corrupted):
    g = corrupted
    r = solve_gnc(g, SolveOptions(), loss="GM")
    precision, recall = split_counts(r.weights, g.is_outlier)
    assert precision > 0.9 and recall > 0.9, (precision, recall)
    t = solve_gnc(g, SolveOptions(), loss="TLS", barc_sq=8.0, known_inliers=g.odometry_mask)
    assert t.extra["barc_sq"] == 8.0
    precision, recall = split_counts(t.weights, g.is_outlier)
    assert precision > 0.9 and recall > 0.9, (precision, recall)
    with pytest.raises(ConfigError):
        solve_gnc(g, SolveOptions(), gauge="constrained")
    with pytest.raises(ConfigError):
        solve_gnc(g, SolveOptions(), loss="Huber")


def test_gnc_tls_3d():
    base = generators.sphere_3d(n_rings=8, poses_per_ring=12, seed=0)
    g = outliers.inject(base, outliers.OutlierSpec(ratio=0.3, seed=1))
    r = solve_gnc(g, SolveOptions(), loss="TLS")
    precision, recall = split_counts(r.weights, g.is_outlier)
    assert precision > 0.9 and recall > 0.9, (precision, recall)
    assert pose_dev(3, g.poses[:1], r.poses[:1]) < 1e-9

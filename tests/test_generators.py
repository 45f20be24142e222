"""Synthetic pose-graph generators: topology, exact ground truth, noise statistics,
determinism, the prefix-scan odometry chain and parameter errors."""
import time

import numpy as np
import pytest
from scipy import stats

from rbench.graph import spanning_tree as initialization, generators as G
from rbench.numerics import lie
from rbench.errors import ConfigError
from rbench.graph.model import EdgeKind, classify_edges

# small instances of every generator, used by the parametrized tests
SMALL = {
    "manhattan2d": dict(n_poses=2000),
    "sphere3d": dict(n_rings=12, poses_per_ring=15),
    "grid3d": dict(nx=5, ny=6, nz=7),
}


def make(gen, **kw):
    return G.generate(gen, **{**SMALL[gen], **kw})


def assert_same_poses(dim, a, b, atol):
    """Equal as rigid transforms (2D angles modulo 2 pi, 3D quaternions up to sign)."""
    np.testing.assert_allclose(lie.to_matrix(dim, a), lie.to_matrix(dim, b), atol=atol, rtol=0)


# ----------------------------------------------------------------------------- counts, kinds
def test_manhattan_counts():
    g = G.manhattan_2d(3500, seed=1)
    assert g.dim == 2 and g.n_poses == 3500
    assert np.count_nonzero(g.odometry_mask) == 3499
    assert g.n_edges == 3499 + g.n_loops
    # comparable to M3500 (1953 loop closures on 3500 poses)
    assert 0.3 * 3500 < g.n_loops < 0.7 * 3500
    assert g.name == "manhattan2d-n3500-s1"


def test_sphere_counts():
    g = G.sphere_3d(10, 12)
    assert g.dim == 3 and g.n_poses == 120
    assert g.n_loops == 9 * 12 and g.n_edges == 119 + 108
    loops = g.loop_mask
    # every loop joins a pose to the same longitude on the previous ring
    np.testing.assert_array_equal(g.edge_j[loops] - g.edge_i[loops], 12)
    np.testing.assert_array_equal(np.sort(g.edge_j[loops]), np.arange(12, 120))
    assert g.name == "sphere3d-10x12-s0"
    assert G.sphere_3d(10, 12, loop_prob=0.5).n_loops < 108


def test_grid_counts():
    g = G.grid_3d(4, 5, 6)
    n = 120
    neighbours = 3 * 5 * 6 + 4 * 4 * 6 + 4 * 5 * 5
    assert g.n_poses == n
    assert g.n_loops == neighbours - (n - 1)  # every non-consecutive lattice neighbour
    assert g.name == "grid3d-4x5x6-s0"
    # loop closures join lattice neighbours
    d = np.abs(g.ground_truth[g.edge_i, :3] - g.ground_truth[g.edge_j, :3]).sum(axis=1)
    np.testing.assert_allclose(d, 1.0, atol=1e-12)


@pytest.mark.parametrize("gen", sorted(SMALL))
def test_edge_kinds(gen):
    g = make(gen)
    n = g.n_poses
    assert g.n_loops > 0
    odo = g.odometry_mask
    # odometry is exactly the consecutive pairs (k, k+1), each once, in order
    np.testing.assert_array_equal(g.edge_i[odo], np.arange(n - 1))
    np.testing.assert_array_equal(g.edge_j[odo], np.arange(1, n))
    assert np.all(g.edge_j[g.loop_mask] - g.edge_i[g.loop_mask] >= 2)
    np.testing.assert_array_equal(g.kind, classify_edges(g.ids[g.edge_i], g.ids[g.edge_j]))
    assert not np.any(g.kind == EdgeKind.PRIOR) and not np.any(g.is_outlier)
    # no duplicate edges
    pairs = g.edge_i * n + g.edge_j
    assert np.unique(pairs).size == g.n_edges
    # edges come ordered by their later end (online order)
    assert np.all(np.diff(g.edge_j) >= 0)


def test_manhattan_loops_revisit_same_cell_and_are_capped():
    g = G.manhattan_2d(3000, seed=4, max_loops_per_pose=3)
    lp = g.loop_mask
    gt = g.ground_truth
    np.testing.assert_array_equal(gt[g.edge_i[lp], :2], gt[g.edge_j[lp], :2])
    assert np.bincount(g.edge_j[lp]).max() <= 3
    assert np.unique(g.edge_i * g.n_poses + g.edge_j).size == g.n_edges  # no duplicates
    assert g.n_loops > G.manhattan_2d(3000, seed=4).n_loops
    assert G.manhattan_2d(3000, seed=4, max_loops_per_pose=0).n_loops == 0


def test_manhattan_grid_geometry():
    g = G.manhattan_2d(5000, seed=2, step=2.5, turn_prob=0.4, uturn_prob=0.1)
    gt = g.ground_truth
    k = gt[:, 2] / (np.pi / 2)
    np.testing.assert_allclose(k, np.round(k), atol=1e-12)  # headings multiples of 90 deg
    cells = gt[:, :2] / 2.5
    np.testing.assert_array_equal(cells, np.round(cells))    # on the grid
    steps = np.diff(cells, axis=0)
    np.testing.assert_array_equal(np.abs(steps).sum(axis=1), 1.0)  # unit moves
    extent = g.meta["generator"]["derived"]["extent"]
    assert extent == 71 and cells.min() >= 0 and cells.max() <= extent - 1
    assert cells.max() == extent - 1  # the walk does reach (and fold at) the boundary
    # heading = direction of the step that arrived at the pose
    np.testing.assert_allclose(np.cos(gt[1:, 2]), steps[:, 0], atol=1e-12)
    np.testing.assert_allclose(np.sin(gt[1:, 2]), steps[:, 1], atol=1e-12)


def test_manhattan_unbounded_roams():
    n = 4000
    free = G.manhattan_2d(n, seed=3, bounded=False, turn_prob=0.05)
    box = G.manhattan_2d(n, seed=3, turn_prob=0.05)
    span = np.ptp(free.ground_truth[:, :2], axis=0).max()
    assert span > np.ptp(box.ground_truth[:, :2], axis=0).max()
    assert box.n_loops > free.n_loops
    assert free.meta["generator"]["derived"]["extent"] is None


def test_sphere_geometry():
    g = G.sphere_3d(8, 10, radius=20.0, add_noise=False)
    t = g.ground_truth[:, :3]
    np.testing.assert_allclose(np.linalg.norm(t, axis=1), 20.0, rtol=1e-12)
    R = lie.quat_to_rotmat(g.ground_truth[:, 3:])
    np.testing.assert_allclose(R[:, :, 2], t / 20.0, atol=1e-12)        # z = outward normal
    np.testing.assert_allclose(R[:, 2, 0], 0.0, atol=1e-12)             # x along the ring
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    lat = np.arcsin(t[:, 2] / 20.0).reshape(8, 10)
    assert np.all(np.diff(lat[:, 0]) > 0) and np.ptp(lat, axis=1).max() < 1e-12


def test_grid_headings():
    g = G.grid_3d(3, 4, 5)
    q = g.ground_truth[:, 3:]
    np.testing.assert_array_equal(q[:, :2], 0.0)                        # yaw only
    yaw = 2 * np.arctan2(q[:, 2], q[:, 3])
    k = yaw / (np.pi / 2)
    np.testing.assert_allclose(k, np.round(k), atol=1e-12)
    cells = g.ground_truth[:, :3]
    # the snake visits every cell exactly once
    assert np.unique(cells, axis=0).shape[0] == 60


# ----------------------------------------------------------------------------- determinism
@pytest.mark.parametrize("gen", sorted(SMALL))
def test_determinism(gen):
    a, b = make(gen, seed=7), make(gen, seed=7)
    for f in ("poses", "edge_i", "edge_j", "measurements", "information", "kind",
              "ground_truth"):
        assert getattr(a, f).tobytes() == getattr(b, f).tobytes(), f
    assert a.content_hash() == b.content_hash() and a.name == b.name
    c = make(gen, seed=8)
    assert c.content_hash() != a.content_hash()
    assert not np.array_equal(c.measurements[:5], a.measurements[:5])


def test_manhattan_noise_does_not_change_topology():
    noisy, exact = G.manhattan_2d(1500, seed=5), G.manhattan_2d(1500, seed=5, add_noise=False)
    np.testing.assert_array_equal(noisy.edge_i, exact.edge_i)
    np.testing.assert_array_equal(noisy.edge_j, exact.edge_j)
    np.testing.assert_array_equal(noisy.ground_truth, exact.ground_truth)


# ----------------------------------------------------------------------------- ground truth
@pytest.mark.parametrize("gen", sorted(SMALL))
def test_zero_noise_is_exact(gen):
    g = make(gen, add_noise=False)
    assert np.abs(g.residuals(g.ground_truth)).max() < 1e-9
    assert_same_poses(g.dim, g.poses, g.ground_truth, atol=1e-8)
    # and the measurements are the ground-truth relative poses themselves
    rel = lie.between(g.dim, g.ground_truth[g.edge_i], g.ground_truth[g.edge_j])
    assert_same_poses(g.dim, g.measurements, rel, atol=1e-12)


@pytest.mark.parametrize("gen", sorted(SMALL))
def test_noisy_initial_guess_is_chained_odometry(gen):
    g = make(gen)
    odo = g.odometry_mask
    # the initial estimate satisfies the odometry exactly and starts at ground truth
    rel = lie.between(g.dim, g.poses[:-1], g.poses[1:])
    assert_same_poses(g.dim, rel, g.measurements[odo], atol=1e-9)
    assert_same_poses(g.dim, g.poses[:1], g.ground_truth[:1], atol=1e-12)
    assert not np.allclose(lie.to_matrix(g.dim, g.poses), lie.to_matrix(g.dim, g.ground_truth),
                           atol=1e-3)


@pytest.mark.parametrize("gen, kw", [
    ("manhattan2d", dict(n_poses=3000, sigma_trans=0.1, sigma_rot_deg=3.0)),
    ("sphere3d", dict(n_rings=30, poses_per_ring=40, sigma_trans=0.2, sigma_rot_deg=2.0)),
    ("grid3d", dict(nx=8, ny=8, nz=8, sigma_trans=0.01, sigma_rot_deg=0.5)),
])
def test_whitened_residuals_are_chi_square(gen, kw):
    g = G.generate(gen, seed=11, **kw)
    d = g.tangent_dim
    x2 = g.mahalanobis_sq(g.ground_truth)
    m = x2.size
    assert abs(x2.mean() - d) < 5 * np.sqrt(2 * d / m)
    assert stats.kstest(x2, "chi2", args=(d,)).pvalue > 1e-3
    # the same check rejects a mis-scaled information matrix
    wrong = g.replace(information=2.0 * g.information).mahalanobis_sq(g.ground_truth)
    assert stats.kstest(wrong, "chi2", args=(d,)).pvalue < 1e-6
    # translation and rotation blocks are each chi-square with dim / d - dim dof
    r = g.residuals(g.ground_truth)
    sig = np.sqrt(np.diag(np.linalg.inv(g.information[0])))
    np.testing.assert_allclose(sig[:g.dim], kw["sigma_trans"])
    np.testing.assert_allclose(sig[g.dim:], np.deg2rad(kw["sigma_rot_deg"]))
    z = r / sig
    assert stats.kstest(z.ravel(), "norm").pvalue > 1e-3


@pytest.mark.parametrize("gen", ["manhattan2d", "sphere3d"])
def test_residuals_of_some_edges_are_those_edges_rows(gen):
    """``residuals`` / ``mahalanobis_sq`` of an edge subset (robust chordal weighs only the
    loop closures) are exactly those rows of the whole, priors included."""
    g = G.generate(gen, seed=5)
    g = g.replace(**{f: np.concatenate([getattr(g, f), getattr(g, f)[:1]])
                     for f in ("measurements", "information", "is_outlier")},
                  edge_i=np.append(g.edge_i, 4), edge_j=np.append(g.edge_j, 4),
                  kind=np.append(g.kind, EdgeKind.PRIOR))
    X = g.poses
    some = np.flatnonzero(np.arange(g.n_edges) % 3 == 1)
    some = np.append(some, g.n_edges - 1)                    # the prior
    assert np.array_equal(g.residuals(X, some), g.residuals(X)[some])
    assert np.array_equal(g.mahalanobis_sq(X, some), g.mahalanobis_sq(X)[some])


# ----------------------------------------------------------------------------- prefix scan
def naive_chain(dim, first, steps):
    out = [np.asarray(first, float)]
    for s in steps:
        out.append(lie.compose(dim, out[-1], s))
    return np.array(out)


def random_steps(dim, n, rng):
    if dim == 2:
        return np.column_stack([rng.normal(size=(n, 2)), rng.uniform(-np.pi, np.pi, n)])
    return np.column_stack([rng.normal(size=(n, 3)), lie.quat_normalize(rng.normal(size=(n, 4)))])


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("n", [1, 2, 3, 8, 37, 64])
def test_vectorized_chaining_matches_sequential(dim, n):
    """Dead reckoning (2D cumsum, 3D pointer jumping) and the spanning-tree chaining of
    edge lists equal a naive sequential composition."""
    rng = np.random.default_rng(100 + n)
    first = random_steps(dim, 1, rng)[0]
    steps = random_steps(dim, n - 1, rng)
    ref = naive_chain(dim, first, steps)
    got = initialization.chain_odometry(dim, first, steps)
    assert got.shape == ref.shape
    assert_same_poses(dim, got, ref, atol=1e-10)
    # the same chain as a shuffled edge list, some edges stored backwards
    order = rng.permutation(n - 1)
    i, j = np.arange(n - 1), np.arange(1, n)
    z = steps.copy()
    flip = rng.random(n - 1) < 0.5
    if n > 1:
        z[flip] = lie.inverse(dim, steps[flip])
    ei, ej = np.where(flip, j, i), np.where(flip, i, j)
    kind = np.zeros(n - 1, np.int8)
    tree = initialization.chain_poses(dim, n, ei[order], ej[order], z[order], kind,
                                      root_pose=first)
    assert_same_poses(dim, tree, ref, atol=1e-10)
    # a tree that is not a path (root in the middle) goes through pointer jumping
    mid = n // 2
    tree = initialization.chain_poses(dim, n, ei, ej, z, kind, root=mid, root_pose=ref[mid])
    assert_same_poses(dim, tree, ref, atol=1e-9)


# ----------------------------------------------------------------------------- registry, names
def test_registry_and_generate():
    assert set(G.GENERATORS) == {"manhattan2d", "sphere3d", "grid3d"}
    a = G.generate("manhattan2d", n_poses=300, seed=2)
    assert a.content_hash() == G.manhattan_2d(300, seed=2).content_hash()
    b = G.generate("synthetic:manhattan2d?n=300&seed=2")
    assert b.content_hash() == a.content_hash()


def test_parse_synthetic_name():
    assert G.parse_synthetic_name("synthetic:manhattan2d?n=1000&seed=3") == (
        "manhattan2d", {"n_poses": 1000, "seed": 3})
    assert G.parse_synthetic_name("synthetic:grid3d") == ("grid3d", {})
    gen, p = G.parse_synthetic_name(
        "synthetic:sphere3d?rings=20&per_ring=30&sigma_rot_deg=0.5&add_noise=false")
    assert gen == "sphere3d"
    assert p == {"n_rings": 20, "poses_per_ring": 30, "sigma_rot_deg": 0.5, "add_noise": False}
    assert isinstance(p["sigma_rot_deg"], float)
    assert G.parse_synthetic_name("synthetic:manhattan2d?extent=none&sigma_trans=1e-3")[1] == {
        "extent": None, "sigma_trans": 0.001}


@pytest.mark.parametrize("gen", sorted(SMALL))
def test_meta_and_synthetic_name_round_trip(gen):
    g = make(gen, seed=4, sigma_trans=0.02)
    info = g.meta["generator"]
    assert info["name"] == gen and info["params"]["seed"] == 4
    assert info["params"]["sigma_trans"] == 0.02 and info["version"] == G.GENERATOR_VERSION
    # plain JSON types only
    assert all(v is None or type(v) in (int, float, bool) for v in info["params"].values())
    again = G.generate(g.meta["synthetic"])
    assert again.content_hash() == g.content_hash()
    again = G.generate(gen, **info["params"])
    assert again.content_hash() == g.content_hash() and again.name == g.name
    # non-default settings are reflected in the name
    assert g.name != make(gen, seed=4).name and g.name.startswith(make(gen, seed=4).name + "-")


@pytest.mark.parametrize("gen, kw", [
    ("nope", {}),
    ("manhattan2d", dict(n_poses=1)),
    ("manhattan2d", dict(n_poses=10.0)),
    ("manhattan2d", dict(n_poses=True)),
    ("manhattan2d", dict(seed=-1)),
    ("manhattan2d", dict(sigma_trans=-0.1)),
    ("manhattan2d", dict(sigma_rot_deg=0.0)),
    ("manhattan2d", dict(sigma_trans=float("nan"))),
    ("manhattan2d", dict(turn_prob=1.5)),
    ("manhattan2d", dict(turn_prob=0.7, uturn_prob=0.5)),
    ("manhattan2d", dict(loop_prob=-0.1)),
    ("manhattan2d", dict(extent=1)),
    ("manhattan2d", dict(step=0)),
    ("manhattan2d", dict(add_noise="yes")),
    ("manhattan2d", dict(bogus=1)),
    ("sphere3d", dict(n_rings=1)),
    ("sphere3d", dict(poses_per_ring=2)),
    ("sphere3d", dict(radius=-1.0)),
    ("grid3d", dict(nx=1, ny=1, nz=1)),
    ("grid3d", dict(nx=0)),
    ("grid3d", dict(sigma_trans=-1)),
])
def test_invalid_parameters_raise_config_error(gen, kw):
    with pytest.raises(ConfigError):
        G.generate(gen, **kw)


@pytest.mark.parametrize("name", [
    "manhattan2d?n=10",                      # missing prefix
    "synthetic:nope?n=10",                   # unknown generator
    "synthetic:manhattan2d?bogus=1",         # unknown key
    "synthetic:manhattan2d?n=ten",           # bad value
    "synthetic:manhattan2d?n=10.5",          # not an integer
    "synthetic:manhattan2d?n=10&n_poses=20",  # repeated (through the alias)
    "synthetic:manhattan2d?add_noise=maybe",
    "synthetic:manhattan2d?n",               # no value
])
def test_bad_synthetic_names(name):
    with pytest.raises(ConfigError):
        G.parse_synthetic_name(name)


def test_generate_validates_values_from_names():
    with pytest.raises(ConfigError):
        G.generate("synthetic:manhattan2d?n=1")


# ----------------------------------------------------------------------------- scale
def test_manhattan_1e5_is_fast_and_consistent():
    t = time.perf_counter()
    g = G.manhattan_2d(100_000, seed=0)
    assert time.perf_counter() - t < 10.0  # generous; about 0.3 s on a laptop core
    assert g.n_poses == 100_000 and np.count_nonzero(g.odometry_mask) == 99_999
    assert 0.3 < g.n_loops / g.n_poses < 0.7


@pytest.mark.slow
def test_manhattan_1e6():
    g = G.manhattan_2d(1_000_000, seed=0)
    assert g.n_poses == 1_000_000
    assert np.count_nonzero(g.odometry_mask) == 999_999
    assert 0.3 < g.n_loops / g.n_poses < 0.7
    assert g.n_edges == 999_999 + g.n_loops

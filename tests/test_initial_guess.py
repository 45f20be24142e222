"""Initial-guess strategies (rbench.init.strategies, rbench.init.chordal): exact recovery on
noise-free graphs, chordal against a dense reference and against GTSAM, robust chordal
under gross outliers, the text form, gate fractions by hand."""
import numpy as np
import pytest
from scipy import stats

from rbench.init import chordal
from rbench.graph import generators, registry
from rbench.numerics import lie
from rbench.errors import ConfigError, RbenchError
from rbench.init.strategies import InitSpec, gate_fractions, initial_poses, strategies
from rbench.graph.model import EdgeKind, PoseGraph
from rbench.graph.outliers import OutlierSpec, inject

GRAPH_STRATEGIES = ("odometry", "spanning-tree", "chordal", "robust-chordal", "lago")
NOISE_FREE = {"manhattan2d": dict(n_poses=200), "sphere3d": dict(n_rings=6, poses_per_ring=12),
              "grid3d": dict(nx=4, ny=3, nz=3)}


def _max_error(dim, a, b) -> float:
    return float(np.abs(lie.log(dim, lie.between(dim, a, b))).max())


def _noise_free(name) -> PoseGraph:
    return generators.generate(name, add_noise=False, **NOISE_FREE[name])


@pytest.mark.parametrize("name", sorted(NOISE_FREE))
@pytest.mark.parametrize("strategy", GRAPH_STRATEGIES)
def test_noise_free_graph_recovers_the_exact_poses(name, strategy):
    g = _noise_free(name)
    if strategy == "lago":
        if g.dim == 3:
            with pytest.raises(ConfigError, match="lago is 2D; use chordal"):
                initial_poses(g, strategy)
            return
        pytest.importorskip("gtsam")
    # start the graph somewhere else so that nothing is copied from its vertices but pose 0
    g = g.replace(poses=np.tile(g.ground_truth[:1], (g.n_poses, 1)))
    r = initial_poses(g, strategy)
    assert _max_error(g.dim, r.poses, g.ground_truth) < (1e-4 if strategy == "lago" else 1e-9)
    # lago holds pose 0 through GTSAM's prior gauge only to ~1e-5: shape exact, relative
    rel = lambda P: lie.between(g.dim, np.broadcast_to(P[0], P.shape), P)  # noqa: E731
    assert _max_error(g.dim, rel(r.poses), rel(g.ground_truth)) < 1e-9
    assert r.time_s >= 0 and r.spec.strategy == strategy


def _noisy_small(dim: int, seed: int = 3) -> PoseGraph:
    """A small noisy graph with per-edge information scaled at random (weights matter) and
    one prior edge (priors enter the linear systems)."""
    g = (generators.generate("manhattan2d", n_poses=40, seed=seed) if dim == 2 else
         generators.generate("sphere3d", n_rings=4, poses_per_ring=8, seed=seed))
    rng = np.random.default_rng(seed)
    info = g.information * rng.uniform(0.2, 5.0, g.n_edges)[:, None, None]
    prior = lie.compose(dim, g.ground_truth[5:6], lie.exp(dim, 0.05 * rng.normal(
        size=(1, lie.tangent_size(dim)))))
    g = g.replace(information=info)
    return g.with_edges([5], [5], prior, g.information[:1], [EdgeKind.PRIOR], [False])


def _dense_rotations(g: PoseGraph) -> np.ndarray:
    """The chordal relaxation written out densely over vec(R) (row-major) of every pose,
    pose 0 eliminated, solved by numpy lstsq, then projected."""
    d, n = g.dim, g.n_poses
    q = d * d
    Z = lie.rotation_matrices(d, g.measurements)
    rot = g.information[:, d:, d:]
    w = np.trace(rot, axis1=1, axis2=2) / (2 * rot.shape[1])
    rows, rhs = [], []
    for e in range(g.n_edges):
        i, j = int(g.edge_i[e]), int(g.edge_j[e])
        A = np.zeros((q, n * q))
        b = np.zeros(q)
        if i == j:                                  # prior: R_i = Z
            A[:, i * q:(i + 1) * q] = np.eye(q)
            b = Z[e].ravel()
        else:                                       # R_j - R_i Z = 0
            A[:, j * q:(j + 1) * q] = np.eye(q)
            A[:, i * q:(i + 1) * q] -= np.kron(np.eye(d), Z[e].T)
        rows.append(np.sqrt(w[e]) * A)
        rhs.append(np.sqrt(w[e]) * b)
    A, b = np.vstack(rows), np.concatenate(rhs)
    R0 = lie.rotation_matrices(d, g.poses[:1])[0].ravel()
    b = b - A[:, :q] @ R0
    x = np.linalg.lstsq(A[:, q:], b, rcond=None)[0]
    M = np.concatenate([R0, x]).reshape(n, d, d)
    out = []
    for m in M:
        U, _, Vt = np.linalg.svd(m)
        D = np.eye(d)
        D[-1, -1] = np.sign(np.linalg.det(U @ Vt))
        out.append(U @ D @ Vt)
    return np.array(out)


@pytest.mark.parametrize("dim", [2, 3])
def test_chordal_rotations_match_a_dense_reference(dim):
    g = _noisy_small(dim)
    R = chordal.Chordal(g, np.ones(g.n_edges, bool)).rotations()
    ref = _dense_rotations(g)
    assert np.abs(R - ref).max() < 1e-9
    # the noise makes it a real least-squares problem: no exact fit
    assert np.abs(R - lie.rotation_matrices(dim, g.ground_truth)).max() > 1e-3


@pytest.mark.parametrize("dim", [2, 3])
def test_chordal_translations_are_the_weighted_least_squares_solution(dim):
    """At the chordal translations the gradient of the translation cost vanishes."""
    g = _noisy_small(dim)
    c = chordal.Chordal(g, np.ones(g.n_edges, bool))
    R = c.rotations()
    t = c.translations(R)
    Q = np.where(c.prior[:, None, None], c.Z_R, R[c.ei] @ c.Z_R)
    W = Q @ c.info_tt @ np.swapaxes(Q, 1, 2)
    rel = np.einsum("eab,eb->ea", R[c.ei], c.Z_t)
    e = np.where(c.prior[:, None], t[c.ei] - c.Z_t, t[c.ej] - t[c.ei] - rel)
    We = np.einsum("eab,eb->ea", W, e)
    grad = np.zeros_like(t)
    np.add.at(grad, c.ej[~c.prior], We[~c.prior])
    np.add.at(grad, c.ei[~c.prior], -We[~c.prior])
    np.add.at(grad, c.ei[c.prior], We[c.prior])
    scale = np.abs(We).max()
    assert np.abs(grad[1:]).max() < 1e-9 * scale
    assert np.abs(t[0] - g.poses[0, :dim]).max() == 0.0      # the anchor stays


@pytest.mark.parametrize("name,ratio", [("manhattan2d", 0.5), ("sphere3d", 0.3)])
def test_robust_chordal_recovers_exact_poses_among_gross_outliers(name, ratio):
    g = inject(_noise_free(name), OutlierSpec(ratio=ratio, seed=2))
    assert g.n_outliers > 10
    poses, info = chordal.robust_chordal(g, np.ones(g.n_edges, bool), chordal.RobustParams())
    assert _max_error(g.dim, poses, g.ground_truth) < 1e-8
    assert np.array_equal(info["weights"][g.loop_mask] < 0.5, g.is_outlier[g.loop_mask])
    assert info["rejected"] == g.n_outliers
    # the plain chordal initialization is pulled away by the same outliers
    assert _max_error(g.dim, initial_poses(g, "chordal").poses, g.ground_truth) > 1e-2
    # and the oracle that drops the labelled outliers is exact again
    r = initial_poses(g, "chordal?outliers=exclude", labelled=True)
    assert _max_error(g.dim, r.poses, g.ground_truth) < 1e-9


def test_robust_chordal_weight_floor_leaves_weak_edges_out_of_the_solves(monkeypatch):
    """The floor (RobustParams.floor): loop closures weighted below it are left out of the
    linear solves -- far fewer edges in the early systems -- and the start is the same as
    without it; a floor far too high is a different start (so the floor is used)."""
    g = inject(generators.manhattan_2d(n_poses=400, seed=3), OutlierSpec(ratio=0.6, seed=1))
    sizes = []
    solve = chordal.LinearLSQ.solve_normal

    def counting(self, on, *args):
        sizes.append(int(np.count_nonzero(on)))
        return solve(self, on, *args)

    monkeypatch.setattr(chordal.LinearLSQ, "solve_normal", counting)
    use = np.ones(g.n_edges, bool)
    p0, i0 = chordal.robust_chordal(g, use, chordal.RobustParams(floor=0.0))
    edges_without, sizes[:] = sum(sizes), []
    p1, i1 = chordal.robust_chordal(g, use, chordal.RobustParams())
    edges_with, sizes[:] = sum(sizes), []
    assert edges_with < edges_without
    assert np.array_equal(i0["weights"] < 0.5, i1["weights"] < 0.5)
    assert _max_error(g.dim, p0, p1) < 1e-6
    p2, i2 = chordal.robust_chordal(g, use, chordal.RobustParams(floor=0.9))
    assert not np.array_equal(i0["weights"] < 0.5, i2["weights"] < 0.5) \
        or _max_error(g.dim, p0, p2) > 1e-6


def test_2d_rotation_projection_is_the_svd_one():
    """project_rotations' closed form in 2D is the nearest rotation (the SVD's answer):
    orthonormal with determinant 1, and equal to the SVD projection."""
    M = np.random.default_rng(0).normal(size=(2000, 2, 2))
    R = chordal.project_rotations(M)
    U, _, Vt = np.linalg.svd(M)
    U[..., -1] *= np.sign(np.linalg.det(U @ Vt))[:, None]
    np.testing.assert_allclose(R, U @ Vt, atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-14)


def test_robust_chordal_solves_its_first_system_by_conjugate_gradients(monkeypatch):
    """The all-edges first solve (every outlier in) is done by preconditioned conjugate
    gradients (chordal.PCG_MAXITER) and the start is the one the factored solve gives;
    with no iterations allowed (``robust-chordal?cg=0``) it is factored instead."""
    g = inject(generators.manhattan_2d(n_poses=400, seed=3), OutlierSpec(ratio=0.8, seed=1))
    answers = []
    pcg = chordal.pcg

    def recording(*args, **kwargs):
        x = pcg(*args, **kwargs)
        answers.append(x is not None)
        return x

    monkeypatch.setattr(chordal, "pcg", recording)
    use = np.ones(g.n_edges, bool)
    p1, i1 = chordal.robust_chordal(g, use, chordal.RobustParams())
    assert answers == [True, True]         # rotations and translations, converged
    answers.clear()
    p0, i0 = chordal.robust_chordal(g, use, chordal.RobustParams(cg=0))
    assert answers == [False, False]       # not tried: factored (robust-chordal?cg=0)
    assert np.array_equal(i0["weights"] < 0.5, i1["weights"] < 0.5)
    assert i1["rejected"] == g.n_outliers
    assert _max_error(g.dim, p0, p1) < 1e-8


def _gtsam_chordal(g: PoseGraph, scale: float = 1.0) -> np.ndarray:
    """``gtsam.InitializePose3.computeOrientationsChordal`` of ``g`` (information times
    ``scale``), through the GTSAM adapter's graph (between factors + a prior on pose 0)."""
    gtsam = pytest.importorskip("gtsam")
    from adapters.gtsam_backend.graph import build

    fg, _, _ = build(g.replace(information=g.information * scale))
    values = gtsam.InitializePose3.computeOrientationsChordal(
        gtsam.InitializePose3.buildPose3graph(fg))
    return np.array([values.atRot3(k).matrix() for k in range(g.n_poses)])


def _deg(A, B):
    return np.degrees(np.linalg.norm(lie.so3_log(np.swapaxes(A, 1, 2) @ B), axis=1))


def _compare_with_gtsam(g: PoseGraph):
    """GTSAM's relaxed problem differs from the paper's in two ways: its weight is
    ``sqrt(Omega_00)`` (GTSAM's first rotation axis), and its anchor is soft -- an extra
    key with a unit-precision prior, to which pose 0 is tied by the prior factor -- so its
    relaxed matrices can shrink against the edges' much larger precisions.  With GTSAM's
    weights and the information scaled by 1e-10 (the unit prior then dominates: a hard
    anchor) the two are the same linear problem."""
    c = chordal.Chordal(g, np.ones(g.n_edges, bool))
    ours = c.rotations()
    as_is = _deg(ours, _gtsam_chordal(g)).max()
    c.w_rot = np.sqrt(g.information[:, 3, 3])
    same = _deg(c.rotations(), _gtsam_chordal(g, 1e-10)).max()
    return ours, as_is, same


def test_chordal_rotations_agree_with_gtsam_initialize_pose3_on_sphere2500(data_dir):
    g = registry.load_dataset("sphere2500")
    ours, as_is, same = _compare_with_gtsam(g)
    assert as_is < 0.5           # measured 0.25 degrees
    assert same < 1e-3


def test_chordal_rotations_agree_with_gtsam_with_uneven_information():
    g = _without_last_edge(_noisy_small(3))
    ours, as_is, same = _compare_with_gtsam(g)
    # information scaled per edge by 0.2..5: the estimates differ by up to about the size
    # of either's error against the truth (1-degree noise)
    assert as_is < 1.5 * _deg(ours, lie.rotation_matrices(3, g.ground_truth)).max()
    assert same < 1e-3


def _without_last_edge(g: PoseGraph) -> PoseGraph:
    return g.replace(**{f: getattr(g, f)[:-1] for f in ("edge_i", "edge_j", "measurements",
                                                        "information", "kind", "is_outlier")})


def test_lago_close_to_chordal_in_2d():
    pytest.importorskip("gtsam")
    g = _noisy_small(2)
    plain = _without_last_edge(g)             # no prior: both hold pose 0
    a, b = (initial_poses(plain, s).poses for s in ("lago", "chordal"))
    assert np.degrees(np.abs(lie.wrap_angle(a[:, 2] - b[:, 2])).max()) < 2.0
    assert np.abs(a[:, :2] - b[:, :2]).max() < 0.5
    # GTSAM's LAGO takes diagonal noise models only
    cross = plain.information.copy()
    cross[:, 0, 1] = cross[:, 1, 0] = 1.0
    with pytest.raises(ConfigError, match="cross terms"):
        initial_poses(plain.replace(information=cross), "lago")
    # with a prior edge LAGO anchors on it (its spanning-tree variant)
    r = initial_poses(g, "lago")
    assert np.degrees(np.abs(lie.wrap_angle(r.poses[5, 2] - g.measurements[-1, 2]))) < 2.0


# ------------------------------------------------------------------------------ text form
@pytest.mark.parametrize("text", [
    "file", "odometry", "odometry?outliers=exclude", "spanning-tree",
    "spanning-tree?edges=odometry", "chordal", "chordal?outliers=exclude",
    "robust-chordal", "robust-chordal?prob=0.9", "robust-chordal?outliers=exclude&step=2",
    "robust-chordal?prob=0.99999999", "robust-chordal?floor=0", "robust-chordal?floor=0.0001",
    "ground-truth+noise?rot_deg=0.1&seed=1",
    "lago", "lago?outliers=exclude", "ground-truth",
    "ground-truth+noise?rot_deg=2&trans_m=0.1&seed=3"])
def test_parse_label_round_trip(text):
    spec = InitSpec.parse(text)
    assert spec.label == text
    assert InitSpec.parse(spec.label) == spec


def test_every_strategy_round_trips_with_defaults():
    assert "lago" in strategies()             # offered by the gtsam plugin
    for s in strategies():
        assert InitSpec.parse(InitSpec(s).label) == InitSpec(s)


def test_defaults_are_omitted_from_the_label():
    assert InitSpec.parse("robust-chordal?prob=0.9999&step=1.4").label == "robust-chordal"


@pytest.mark.parametrize("text,match", [
    ("dijkstra", "unknown initial guess"),
    ("chordal?prob=0.9", "unknown parameter 'prob'"),
    ("file?outliers=exclude", "file takes none"),
    ("robust-chordal?prob=high", "not a number"),
    ("robust-chordal?prob=1.5", "probability in"),
    ("robust-chordal?step=1", "step must be > 1"),
    ("robust-chordal?floor=1", "a weight in"),
    ("robust-chordal?floor=-0.1", "a weight in"),
    ("odometry?outliers=maybe", "use include or exclude"),
    ("spanning-tree?edges=loops", "use all or odometry"),
    ("ground-truth+noise?rot_deg=-1", ">= 0"),
    ("robust-chordal?prob", "unknown parameter"),
])
def test_bad_text_is_a_config_error(text, match):
    with pytest.raises(ConfigError, match=match):
        InitSpec.parse(text)


# ------------------------------------------------------------------------------ plugins
class Shift:
    """A plugin offering one initial guess, ``shift``: the graph's poses 1 m further in x;
    it keeps the edge masks it was given in ``seen``."""

    initial_guesses = ("shift",)
    seen: list = []

    def initial_guess(self, strategy, graph, use):
        assert strategy == "shift"
        Shift.seen.append(use)
        return graph.poses + [1.0, 0.0, 0.0]


class Short(Shift):
    """A faulty plugin: one pose short."""

    initial_guesses = ("short",)

    def initial_guess(self, strategy, graph, use):
        return graph.poses[1:]


@pytest.fixture
def shift_plugin(monkeypatch):
    """``shift`` (and the faulty ``short``) installed, and a plugin that fails to load."""
    from importlib import metadata

    from rbench import plugins

    real = metadata.entry_points
    extra = [metadata.EntryPoint("shift", f"{__name__}:Shift", plugins.ENTRY_POINT_GROUP),
             metadata.EntryPoint("short", f"{__name__}:Short", plugins.ENTRY_POINT_GROUP),
             metadata.EntryPoint("broken", "no_such_module:X", plugins.ENTRY_POINT_GROUP)]

    def eps(**kw):
        found = real(**kw)
        return list(found) + extra if kw.get("group") == plugins.ENTRY_POINT_GROUP else found

    monkeypatch.setattr(metadata, "entry_points", eps)
    monkeypatch.setattr(Shift, "seen", [])
    return Shift.seen


def test_a_plugin_adds_an_initial_guess(shift_plugin):
    """A strategy a plugin declares is parsed, labelled and computed like rbench's own, on
    the edges its ``outliers`` key leaves."""
    g = inject(generators.generate("manhattan2d", n_poses=40, seed=1), OutlierSpec(count=3))
    assert "shift" in strategies()
    spec = InitSpec.parse("shift?outliers=exclude")
    assert spec.label == "shift?outliers=exclude" and InitSpec.parse(spec.label) == spec
    r = initial_poses(g, spec, labelled=True)
    assert np.array_equal(r.poses, g.poses + [1.0, 0.0, 0.0]) and r.spec == spec
    assert len(shift_plugin) == 1 and np.array_equal(shift_plugin[0], ~g.is_outlier)
    with pytest.raises(ConfigError, match="unknown parameter 'edges' .takes outliers"):
        InitSpec.parse("shift?edges=all")
    with pytest.raises(RbenchError, match=r"short plugin returned poses of shape \(39, 3\)"):
        initial_poses(g, "short")


def test_an_unknown_guess_names_the_plugins_that_failed_to_load(shift_plugin):
    with pytest.raises(ConfigError, match=r"unknown initial guess 'dijkstra'; choose from "
                       r"file, .*, ground-truth\+noise, .*shift.*; plugins that failed to "
                       r"load: broken \(failed to load"):
        InitSpec.parse("dijkstra?outliers=exclude")


# ------------------------------------------------------------------------------ gate fractions
def _tiny() -> PoseGraph:
    """Four poses on a line 1 m apart; odometry exact; loop closures 1->3 exact and 0->3
    measured 2.9 m (x error 0.1 m) with information 2000 I: x2 = 2000 * 0.1^2 = 20; an
    outlier 0->2 measured (0, 5, 0): Z^-1 X_0^-1 X_2 = (2, -5, 0), x2 = 100 * 29 = 2900."""
    poses = np.array([[k, 0.0, 0.0] for k in range(4)])
    ei, ej = [0, 1, 2, 1, 0, 0], [1, 2, 3, 3, 3, 2]
    Z = np.array([[1, 0, 0], [1, 0, 0], [1, 0, 0], [2, 0, 0], [2.9, 0, 0], [0, 5, 0]], float)
    info = np.stack([100 * np.eye(3)] * 4 + [2000 * np.eye(3), 100 * np.eye(3)])
    return PoseGraph.build(2, np.arange(4), poses, ei, ej, Z, info,
                           is_outlier=[False] * 5 + [True], ground_truth=poses)


def test_gate_fractions_by_hand():
    g = _tiny()
    assert np.allclose(g.mahalanobis_sq(g.poses), [0, 0, 0, 0, 20, 2900])
    assert stats.chi2.ppf(0.99, 3) < 20 < stats.chi2.ppf(0.9999, 3)
    f = gate_fractions(g, g.poses, labelled=True)
    assert f == {"gate_prob": 0.99, "true_loops_over_gate": 0.5, "outliers_over_gate": 1.0}
    f = gate_fractions(g, g.poses, labelled=True, prob=0.9999)
    assert f["true_loops_over_gate"] == 0.0 and f["outliers_over_gate"] == 1.0
    f = gate_fractions(g, g.poses, labelled=False)
    assert f["true_loops_over_gate"] is None and f["outliers_over_gate"] is None
    clean = g.replace(is_outlier=np.zeros(g.n_edges, bool))
    assert gate_fractions(clean, g.poses, labelled=True)["outliers_over_gate"] is None


# ------------------------------------------------------------------------------ others
def test_ground_truth_noise_is_byte_identical_for_a_seed():
    g = _noise_free("sphere3d")
    a = initial_poses(g, "ground-truth+noise?rot_deg=2&trans_m=0.1&seed=3").poses
    b = initial_poses(g, "ground-truth+noise?rot_deg=2&trans_m=0.1&seed=3").poses
    c = initial_poses(g, "ground-truth+noise?rot_deg=2&trans_m=0.1&seed=4").poses
    assert a.tobytes() == b.tobytes()
    assert a.tobytes() != c.tobytes()
    assert _max_error(3, a, g.ground_truth) > 1e-3


def test_disconnected_odometry_is_a_config_error():
    g = _noise_free("manhattan2d")
    gap = int(np.flatnonzero((g.edge_i == 50) & (g.edge_j == 51))[0])
    keep = np.arange(g.n_edges) != gap
    g = g.replace(**{f: getattr(g, f)[keep] for f in ("edge_i", "edge_j", "measurements",
                                                      "information", "kind", "is_outlier")})
    with pytest.raises(ConfigError, match="odometry edges .* unreachable"):
        initial_poses(g, "odometry")
    for s in ("spanning-tree", "chordal"):      # loop closures bridge the gap
        assert _max_error(2, initial_poses(g, s).poses, g.ground_truth) < 1e-9
    with pytest.raises(ConfigError, match="robust-chordal: the odometry edges and priors"):
        initial_poses(g, "robust-chordal")          # it may reject every bridge


def test_chordal_on_a_disconnected_graph_is_a_config_error():
    g = _noise_free("manhattan2d")
    cut = (g.edge_i < 100) != (g.edge_j < 100)
    g = g.replace(**{f: getattr(g, f)[~cut] for f in ("edge_i", "edge_j", "measurements",
                                                      "information", "kind", "is_outlier")})
    for s in ("chordal", "robust-chordal"):
        with pytest.raises(ConfigError, match="unconnected to the first pose"):
            initial_poses(g, s)


def _dense_lsq(n, k, ei, ej, A, B, W, c, fixed, x_fixed, w):
    """The weighted linear least squares of :class:`chordal.LinearLSQ`, by dense normal
    equations over every pose, the anchors eliminated by hand."""
    r = c.shape[2]
    H, g = np.zeros((n * k, n * k)), np.zeros((n * k, r))
    for e in range(ei.size):
        J = np.zeros((k, n * k))
        J[:, ei[e] * k:(ei[e] + 1) * k] += A[e]
        J[:, ej[e] * k:(ej[e] + 1) * k] += B[e]
        H += w[e] * J.T @ W[e] @ J
        g += w[e] * J.T @ W[e] @ c[e]
    fix = (fixed[:, None] * k + np.arange(k)).ravel()
    free = np.setdiff1d(np.arange(n * k), fix)
    x = np.zeros((n * k, r))
    x[fix] = x_fixed.reshape(-1, r)
    x[free] = np.linalg.solve(H[np.ix_(free, free)], g[free] - H[np.ix_(free, fix)] @ x[fix])
    return x.reshape(n, k, r)


@pytest.mark.parametrize("dim", [2, 3])
def test_chordal_stages_weighted_are_their_generic_linear_least_squares(dim):
    """Chordal's stages form their normal equations the cheap way (rotation blocks formed
    once and scaled by the weights, translation blocks +-W on the solve's edges only); with
    weights, some 0, and a prior, they solve what :meth:`chordal.LinearLSQ.solve` solves
    from the stages' ``A, B, W, c`` written out."""
    g = _noisy_small(dim)
    c = chordal.Chordal(g, np.ones(g.n_edges, bool))
    rng = np.random.default_rng(4)
    w = np.where(g.loop_mask, rng.uniform(0.0, 1.0, g.n_edges), 1.0)
    w[np.flatnonzero(g.loop_mask)[::3]] = 0.0
    w[g.kind == EdgeKind.PRIOR] = 0.5                  # its right-hand side is weighed too
    eye = np.broadcast_to(np.eye(dim), c.Z_R.shape)
    lsq = chordal.LinearLSQ(g.n_poses, dim, c.ei, c.ej, c.fix)
    W_rot = c.w_rot[:, None, None] * np.eye(dim)
    U = lsq.solve(c.A_rot, c.B_rot, W_rot, c.c_rot, np.swapaxes(c.R_fix, 1, 2), w)
    R_want = chordal.project_rotations(np.swapaxes(U, 1, 2))
    R = c.rotations(w)
    assert np.abs(R - R_want).max() < 1e-12
    Q = np.where(c.prior[:, None, None], c.Z_R, R[c.ei] @ c.Z_R)
    target = np.where(c.prior[:, None], c.Z_t, np.einsum("eab,eb->ea", R[c.ei], c.Z_t))
    A = np.where(c.prior[:, None, None], eye, -eye)
    B = np.where(c.prior[:, None, None], 0.0, eye)
    t_want = lsq.solve(A, B, Q @ c.info_tt @ np.swapaxes(Q, 1, 2), target[:, :, None],
                       c.t_fix[:, :, None], w)[:, :, 0]
    t = c.translations(R, w)
    assert np.abs(t - t_want).max() < 1e-9 * max(1.0, np.abs(t_want).max())
    assert np.abs(t - c.translations(R, np.ones(g.n_edges))).max() > 1e-6   # weights used


@pytest.mark.parametrize("k", [2, 3])
def test_linear_lsq_is_the_dense_weighted_least_squares_solution(k):
    """LinearLSQ (its edges' blocks filled into a kept CSC pattern) solves the same problem
    as dense normal equations: anchors held, priors (i == j, B = 0), zero-weight edges left
    out; the pattern kept across a change of weights and rebuilt when an edge drops; the
    conjugate-gradient path (``whole``) gives the factored answer."""
    rng = np.random.default_rng(7)
    n, r = 12, 2
    ring = np.arange(n)
    ei = np.concatenate([ring[:-1], rng.integers(0, n, 10), [3, 5]])
    ej = np.concatenate([ring[1:], rng.integers(0, n, 10), [3, 5]])
    m = ei.size
    prior = ei == ej
    A = rng.normal(size=(m, k, k))
    B = np.where(prior[:, None, None], 0.0, rng.normal(size=(m, k, k)))
    M = rng.normal(size=(m, k, k))
    W = M @ np.swapaxes(M, 1, 2) + k * np.eye(k)
    c = rng.normal(size=(m, k, r))
    fixed = np.array([0, 7])
    x_fixed = rng.normal(size=(2, k, r))
    lsq = chordal.LinearLSQ(n, k, ei, ej, fixed)
    loops = np.arange(m) >= n - 1
    for w in (np.ones(m), np.where(loops, rng.uniform(0.1, 1, m), 1.0),
              np.where(loops & (np.arange(m) % 3 == 0), 0.0, 1.0)):
        want = _dense_lsq(n, k, ei, ej, A, B, W, c, fixed, x_fixed, w)
        got = lsq.solve(A, B, W, c, x_fixed, w)
        assert np.abs(got - want).max() < 1e-9 * max(1.0, np.abs(want).max())
        cg = lsq.solve(A, B, W, c, x_fixed, w, whole=~loops, cg=200)
        assert np.abs(cg - want).max() < 1e-7 * max(1.0, np.abs(want).max())
    assert lsq.solver.stats["analyze_calls"] == 2      # weights changed, then an edge set

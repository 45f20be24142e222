"""Outlier injection (rbench.graph.outliers): counts, labels, determinism, the statistics of
every endpoint / measurement / information model, consistency rejection and errors."""
import dataclasses
import json
import math

import numpy as np
import pytest
from scipy import stats

from rbench.numerics import lie
from rbench.errors import ConfigError
from rbench.graph.model import EdgeKind, PoseGraph
from rbench.graph.outliers import (SPEC_VERSION, OutlierSpec, information_matrix, inject,
                             n_outliers_for)

N = 200
N_LOOPS = 10
P_MIN = 1e-3  # significance for statistical tests; all seeds are fixed, so no flakiness


# ----------------------------------------------------------------------------- fixtures
def _chain(dim, n=N, n_loops=N_LOOPS, seed=7, gt=True):
    """A chain of ``n`` poses whose odometry and loop closures agree with the ground
    truth; every loop closure has its own information matrix so copies are traceable."""
    rng = np.random.default_rng(seed)
    d = lie.tangent_size(dim)
    steps = np.zeros((n - 1, d))
    steps[:, 0] = 1.0
    steps[:, 1:dim] = rng.normal(0, 0.2, (n - 1, dim - 1))
    steps[:, dim:] = rng.normal(0, 0.1, (n - 1, d - dim))
    inc = lie.exp(dim, steps)
    X = [lie.identity(dim)]
    for s in inc:
        X.append(lie.compose(dim, X[-1], s))
    X = np.array(X)
    if n >= 25:
        li = rng.choice(n - 20, n_loops, replace=False)
        lj = li + rng.integers(5, 20, n_loops)
    else:  # tiny graphs: the shortest loop closures there are
        li = rng.choice(n - 2, n_loops, replace=False)
        lj = li + 2
    ei = np.concatenate([np.arange(n - 1), li])
    ej = np.concatenate([np.arange(1, n), lj])
    Z = lie.between(dim, X[ei], X[ej])
    info = np.tile(np.eye(d), (ei.size, 1, 1))
    info[n - 1:] *= (10.0 + np.arange(n_loops))[:, None, None]  # distinct per loop closure
    init = lie.compose(dim, X, lie.exp(dim, rng.normal(0, 0.01, (n, d))))
    return PoseGraph.build(dim, np.arange(n) + 100, init, ei, ej, Z, info,
                           ground_truth=X if gt else None, name=f"chain{dim}d",
                           meta={"source": "test"})


@pytest.fixture(scope="module")
def g2():
    return _chain(2)


@pytest.fixture(scope="module")
def g3():
    return _chain(3)


@pytest.fixture(scope="module", params=[2, 3], ids=["2d", "3d"])
def g(request, g2, g3):
    return g2 if request.param == 2 else g3


def _new(graph, out):
    """The appended edges as a dict of arrays."""
    m = graph.n_edges
    return {f: getattr(out, f)[m:] for f in ("edge_i", "edge_j", "measurements",
                                             "information", "kind", "is_outlier")}


# ----------------------------------------------------------------------------- counts
@pytest.mark.parametrize("ratio, expected", [(0.0, 0), (0.5, N_LOOPS), (0.8, 4 * N_LOOPS),
                                             (0.1, 1), (0.25, 3)])
def test_ratio_counts(g, ratio, expected):
    out = inject(g, OutlierSpec(ratio=ratio, seed=1))
    assert out.n_edges - g.n_edges == expected
    assert out.n_outliers == expected
    assert out.meta["outliers"]["n_outliers"] == expected
    assert out.meta["outliers"]["n_original_loops"] == N_LOOPS
    if expected:  # fraction of outliers among the corrupted graph's loop closures
        assert abs(out.n_outliers / out.n_loops - ratio) <= 0.5 / out.n_loops


def test_count_and_rounding():
    assert n_outliers_for(OutlierSpec(count=7), 1000) == 7
    assert n_outliers_for(OutlierSpec(count=0), 5) == 0
    assert n_outliers_for(OutlierSpec(ratio=0.5), 37) == 37
    assert n_outliers_for(OutlierSpec(ratio=0.8), 37) == 148
    assert n_outliers_for(OutlierSpec(ratio=0.2), 2) == 1     # 0.5 -> half up, not to even
    assert n_outliers_for(OutlierSpec(ratio=0.2), 6) == 2     # 1.5 -> 2
    assert n_outliers_for(OutlierSpec(ratio=0.9), 0) == 0     # no loops, no ratio outliers
    assert n_outliers_for(OutlierSpec(ratio=0.3), 100) == 43  # 42.857...
    with pytest.raises(ConfigError):
        n_outliers_for(OutlierSpec(ratio=0.3), -1)


def test_count_on_graph(g):
    out = inject(g, OutlierSpec(count=13, model="group", group_size=5))
    assert out.n_outliers == 13


# ----------------------------------------------------------------------------- labels
def test_labels_and_originals_untouched(g):
    out = inject(g, OutlierSpec(count=50, seed=3))
    m = g.n_edges
    for f in ("edge_i", "edge_j", "measurements", "information", "kind", "is_outlier"):
        np.testing.assert_array_equal(getattr(out, f)[:m], getattr(g, f))
    for f in ("ids", "poses", "fixed", "ground_truth"):
        np.testing.assert_array_equal(getattr(out, f), getattr(g, f))
    new = _new(g, out)
    assert np.all(new["kind"] == EdgeKind.LOOP)
    assert np.all(new["is_outlier"])
    assert not np.any(out.is_outlier[:m])
    assert out.n_loops == g.n_loops + 50
    assert out.meta["source"] == "test" and "outliers" not in g.meta
    assert out.name == g.name


def test_meta_and_spec_roundtrip(g2):
    spec = OutlierSpec(ratio=0.3, seed=9, model="local-group", window=7, group_size=3,
                       measurement="gaussian", information=[1, 2, 3],
                       reject_consistent=True, reject_prob=0.9)
    assert spec.information == (1.0, 2.0, 3.0)
    d = spec.to_dict()
    assert d["version"] == SPEC_VERSION and d["information"] == [1.0, 2.0, 3.0]
    assert OutlierSpec.from_dict(json.loads(json.dumps(d))) == spec
    out = inject(g2, spec)
    meta = out.meta["outliers"]
    json.dumps(meta)
    assert meta == d | {"n_outliers": n_outliers_for(spec, N_LOOPS),
                        "n_original_loops": N_LOOPS, "reference": "ground_truth"}
    assert OutlierSpec.from_dict(meta) == spec
    with pytest.raises(ConfigError, match="unknown key"):
        OutlierSpec.from_dict(d | {"rate": 0.1})
    with pytest.raises(ConfigError, match="version"):
        OutlierSpec.from_dict(d | {"version": SPEC_VERSION + 1})


def test_reference_recorded(g2):
    spec = OutlierSpec(count=3)
    assert inject(g2, spec).meta["outliers"]["reference"] == "ground_truth"
    no_gt = g2.replace(ground_truth=None)
    assert inject(no_gt, spec).meta["outliers"]["reference"] == "initial"
    assert inject(g2, spec, reference=g2.poses).meta["outliers"]["reference"] == "given"


def test_reference_changes_uniform_extent(g2):
    spec = OutlierSpec(count=2000)
    big = g2.ground_truth * np.array([10.0, 10.0, 1.0])
    t_gt = _new(g2, inject(g2, spec))["measurements"][:, :2]
    t_big = _new(g2, inject(g2, spec, reference=big))["measurements"][:, :2]
    np.testing.assert_allclose(t_big, 10.0 * t_gt, rtol=1e-12)


# ----------------------------------------------------------------------------- determinism
@pytest.mark.parametrize("model", ["random", "local", "group", "local-group"])
@pytest.mark.parametrize("measurement", ["uniform", "gaussian"])
def test_determinism(g, model, measurement):
    spec = OutlierSpec(count=60, seed=5, model=model, measurement=measurement)
    a, b = inject(g, spec), inject(g, spec)
    for f in ("edge_i", "edge_j", "measurements", "information", "kind", "is_outlier"):
        assert getattr(a, f).tobytes() == getattr(b, f).tobytes()
    assert a.content_hash() == b.content_hash()
    c = inject(g, dataclasses.replace(spec, seed=6))
    assert not np.array_equal(a.edge_i, c.edge_i)
    assert not np.array_equal(a.measurements, c.measurements)


def test_pinned_endpoints(g2):
    """The draw order is part of the reproducibility contract (SPEC_VERSION): integer
    draws from PCG64 are platform independent, so these values must never change."""
    out = _new(g2, inject(g2, OutlierSpec(count=6, seed=0)))
    assert out["edge_i"].tolist() == [82, 118, 124, 62, 85, 43]
    assert out["edge_j"].tolist() == [129, 188, 67, 163, 181, 50]


# ----------------------------------------------------------------------------- endpoints
def test_random_endpoints_uniform(g2):
    k = 20000
    new = _new(g2, inject(g2, OutlierSpec(count=k, seed=11)))
    i, j = new["edge_i"], new["edge_j"]
    assert np.all(np.abs(i - j) >= 2)
    # uniform over ordered pairs with |i - j| >= 2: P(i) is proportional to its partners
    partners = np.full(N, N - 3.0)
    partners[[0, -1]] = N - 2.0
    expected = k * partners / partners.sum()
    for end in (i, j):
        counts = np.bincount(end, minlength=N)
        assert stats.chisquare(counts, expected).pvalue > P_MIN
        assert abs(end.mean() - (N - 1) / 2) < 3 * N / math.sqrt(12 * k) + 0.5
    assert abs(np.mean(i < j) - 0.5) < 4 * 0.5 / math.sqrt(k)  # not sorted
    # the pair difference follows the triangular law of two independent uniforms
    diff = np.abs(i - j)
    exp_diff = np.array([2.0 * (N - s) for s in range(2, N)])
    hist = np.bincount(diff, minlength=N)[2:]
    assert stats.chisquare(hist, k * exp_diff / exp_diff.sum()).pvalue > P_MIN


@pytest.mark.parametrize("window", [2, 5, 20])
def test_local_window(g2, window):
    k = 20000
    new = _new(g2, inject(g2, OutlierSpec(count=k, seed=12, model="local", window=window)))
    i, j = new["edge_i"], new["edge_j"]
    off = j - i
    assert np.all((np.abs(off) >= 2) & (np.abs(off) <= window))
    assert np.all((i >= 0) & (i < N) & (j >= 0) & (j < N))
    assert abs(np.mean(off > 0) - 0.5) < 4 * 0.5 / math.sqrt(k)
    # away from the ends the offset is uniform over {-w..-2, 2..w}
    inner = (np.minimum(i, j) >= window) & (np.maximum(i, j) < N - window)
    vals = np.concatenate([np.arange(-window, -1), np.arange(2, window + 1)])
    hist = np.array([np.count_nonzero(off[inner] == v) for v in vals])
    assert hist.sum() > 0.5 * k
    assert stats.chisquare(hist).pvalue > P_MIN
    # the window is clipped at the ends, not abandoned: the first and last poses are used
    assert {0, N - 1} <= set(np.concatenate([i, j]).tolist())


def test_local_order_is_random():
    """``i`` is uniform and ``j`` uniform in its clipped window, then a fair coin orders
    the pair, so ``edge_i`` and ``edge_j`` share one law, (P_first + P_second) / 2.  On a
    short graph the ends make the two laws very different, so a missing coin shows."""
    n, w, k = 12, 2, 20000
    small = _chain(2, n=n, n_loops=2, seed=3)
    new = _new(small, inject(small, OutlierSpec(count=k, seed=15, model="local", window=w)))
    p_first = np.full(n, 1.0 / n)
    p_second = np.zeros(n)
    for i in range(n):
        partners = [j for j in range(max(0, i - w), min(n, i + w + 1)) if abs(i - j) >= 2]
        p_second[partners] += 1.0 / n / len(partners)
    expected = k * (p_first + p_second) / 2
    for end in (new["edge_i"], new["edge_j"]):
        assert stats.chisquare(np.bincount(end, minlength=n), expected).pvalue > P_MIN


def test_local_tiny_graph():
    """With 3 poses only (0, 2) and (2, 0) are valid; the middle pose has no partner."""
    small = _chain(2, n=3, n_loops=1, seed=1)
    new = _new(small, inject(small, OutlierSpec(count=200, model="local", seed=2)))
    pairs = set(zip(new["edge_i"].tolist(), new["edge_j"].tolist()))
    assert pairs == {(0, 2), (2, 0)}
    new = _new(small, inject(small, OutlierSpec(count=200, model="random", seed=2)))
    assert set(zip(new["edge_i"].tolist(), new["edge_j"].tolist())) == {(0, 2), (2, 0)}


@pytest.mark.parametrize("model", ["group", "local-group"])
def test_groups(g, model):
    gs, count, window = 5, 23, 6
    out = inject(g, OutlierSpec(count=count, seed=13, model=model, group_size=gs,
                                window=window))
    new = _new(g, out)
    assert new["edge_i"].size == count
    starts = np.arange(0, count, gs)
    sizes = np.diff(np.append(starts, count))
    assert sizes.tolist() == [5, 5, 5, 5, 3]       # last group truncated
    for s, sz in zip(starts, sizes):
        sl = slice(s, s + sz)
        np.testing.assert_array_equal(new["edge_i"][sl], new["edge_i"][s] + np.arange(sz))
        np.testing.assert_array_equal(new["edge_j"][sl], new["edge_j"][s] + np.arange(sz))
        assert np.all(new["measurements"][sl] == new["measurements"][s])
        assert np.all(new["information"][sl] == new["information"][s])
    assert len({new["measurements"][s].tobytes() for s in starts}) == len(starts)
    assert np.all(np.abs(new["edge_i"] - new["edge_j"]) >= 2)
    assert new["edge_i"].max() < N and new["edge_j"].max() < N
    if model == "local-group":
        assert np.all(np.abs(new["edge_i"] - new["edge_j"]) <= window)


def test_group_starts_cover_range(g2):
    """Group starts range over 0..n-g (so the last pose can be hit) and never beyond."""
    gs = 10
    new = _new(g2, inject(g2, OutlierSpec(count=20000, seed=14, model="group",
                                          group_size=gs)))
    si, sj = new["edge_i"][::gs], new["edge_j"][::gs]
    assert max(si.max(), sj.max()) == N - gs
    assert min(si.min(), sj.min()) == 0
    assert max(new["edge_i"].max(), new["edge_j"].max()) == N - 1
    assert np.all(np.abs(si - sj) >= 2)


def test_group_size_one_is_random(g2):
    a = inject(g2, OutlierSpec(count=40, seed=4, model="group", group_size=1))
    b = inject(g2, OutlierSpec(count=40, seed=4, model="random"))
    np.testing.assert_array_equal(a.edge_i, b.edge_i)
    np.testing.assert_array_equal(a.measurements, b.measurements)


# ----------------------------------------------------------------------------- measurements
def test_uniform_rotation_3d_haar(g3):
    new = _new(g3, inject(g3, OutlierSpec(count=20000, seed=21)))
    q = new["measurements"][:, 3:]
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    assert np.all(q[:, 3] >= 0)
    theta = 2.0 * np.arccos(np.clip(q[:, 3], -1.0, 1.0))
    # Haar measure: density (1 - cos t) / pi on [0, pi], CDF (t - sin t) / pi
    assert stats.kstest(theta, lambda t: (t - np.sin(t)) / np.pi).pvalue > P_MIN
    # ... and the rotation axis is isotropic
    axis = q[:, :3] / np.linalg.norm(q[:, :3], axis=1, keepdims=True)
    for c in range(3):  # each component of a uniform unit vector is uniform on [-1, 1]
        assert stats.kstest(axis[:, c], stats.uniform(-1, 2).cdf).pvalue > P_MIN


def test_uniform_rotation_2d(g2):
    new = _new(g2, inject(g2, OutlierSpec(count=20000, seed=22)))
    th = new["measurements"][:, 2]
    assert np.all((th >= -np.pi) & (th < np.pi))
    assert stats.kstest(th, stats.uniform(-np.pi, 2 * np.pi).cdf).pvalue > P_MIN


def test_uniform_translation_extent(g):
    dim = g.dim
    # a reference with a different extent on each axis, so that axes cannot be mixed up
    ref = g.ground_truth.copy()
    ref[:, :dim] *= np.array([1.0, 3.0, 0.5][:dim])
    L = np.ptp(ref[:, :dim], axis=0)
    assert len(set(np.round(L, 6))) == dim
    new = _new(g, inject(g, OutlierSpec(count=20000, seed=23), reference=ref))
    t = new["measurements"][:, :dim]
    for a in range(dim):
        assert np.all(np.abs(t[:, a]) <= L[a])
        assert np.max(np.abs(t[:, a])) > 0.99 * L[a]
        assert stats.kstest(t[:, a], stats.uniform(-L[a], 2 * L[a]).cdf).pvalue > P_MIN


def test_gaussian_measurement_std(g):
    st, sr_deg = 0.3, 10.0
    k = 20000
    new = _new(g, inject(g, OutlierSpec(count=k, seed=24, measurement="gaussian",
                                        sigma_trans=st, sigma_rot_deg=sr_deg)))
    Z = new["measurements"]
    dim = g.dim
    t = Z[:, :dim]
    w = lie.log(dim, Z)[:, dim:] if dim == 3 else Z[:, 2:3]
    tol = 4 / math.sqrt(2 * k)  # relative standard error of a sample std, 4 sigma
    for comps, sigma in ((t, st), (w, math.radians(sr_deg))):
        for c in comps.T:
            assert abs(c.std() / sigma - 1.0) < tol
            assert abs(c.mean()) < 4 * sigma / math.sqrt(k)
            assert stats.kstest(c, stats.norm(0, sigma).cdf).pvalue > P_MIN
    if dim == 3:
        assert np.all(Z[:, 6] >= 0)


# ----------------------------------------------------------------------------- information
def test_copy_information(g):
    new = _new(g, inject(g, OutlierSpec(count=500, seed=31)))
    loop_info = g.information[g.loop_mask]
    scale = new["information"][:, 0, 0]
    assert set(scale.tolist()) <= set(loop_info[:, 0, 0].tolist())
    assert len(set(scale.tolist())) == N_LOOPS  # all of them get picked eventually
    match = np.all(new["information"][:, None] == loop_info[None], axis=(2, 3))
    assert np.all(match.any(axis=1))


def test_copy_information_falls_back_to_odometry():
    gr = _chain(3, n_loops=0)
    odo = gr.information[gr.odometry_mask]
    odo_var = gr.replace(information=odo * np.linspace(1, 2, odo.shape[0])[:, None, None])
    new = _new(odo_var, inject(odo_var, OutlierSpec(count=50, seed=32)))
    match = np.all(new["information"][:, None] == odo_var.information[None], axis=(2, 3))
    assert np.all(match.any(axis=1))


@pytest.mark.parametrize("dim, values, expected", [
    (2, [1, 2, 3], np.diag([1.0, 2, 3])),
    (2, [4, 1, 0, 5, 0, 6], np.array([[4.0, 1, 0], [1, 5, 0], [0, 0, 6]])),
    (3, [1, 2, 3, 4, 5, 6], np.diag([1.0, 2, 3, 4, 5, 6])),
    (3, None, None),
])
def test_explicit_information(g2, g3, dim, values, expected):
    if values is None:  # full 3D upper triangle of a random SPD matrix
        A = np.random.default_rng(0).normal(size=(6, 6))
        expected = A @ A.T + 6 * np.eye(6)
        values = expected[np.triu_indices(6)].tolist()
    gr = g2 if dim == 2 else g3
    spec = OutlierSpec(count=9, seed=33, information=values, model="group", group_size=2)
    np.testing.assert_allclose(information_matrix(spec, dim), expected, rtol=0, atol=1e-15)
    new = _new(gr, inject(gr, spec))
    np.testing.assert_allclose(new["information"],
                               np.broadcast_to(expected, (9,) + expected.shape),
                               rtol=0, atol=1e-15)


# ----------------------------------------------------------------------------- rejection
def _clustered(dim, n=60):
    """A reference in which half the poses coincide at the identity: near-identity
    outliers between two of those look like perfect inliers."""
    ref = lie.identity(dim, n)
    ref[n // 2:, 0] = 100.0 + np.arange(n - n // 2)
    d = lie.tangent_size(dim)
    ei, ej = np.arange(n - 1), np.arange(1, n)
    return PoseGraph.build(dim, np.arange(n), ref, ei, ej,
                           lie.between(dim, ref[ei], ref[ej]),
                           np.tile(np.eye(d), (n - 1, 1, 1)), ground_truth=ref)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("model", ["random", "local-group"])
def test_reject_consistent(dim, model):
    gr = _clustered(dim)
    d = lie.tangent_size(dim)
    thr = stats.chi2.ppf(0.99, d)
    kw = dict(count=300, seed=41, model=model, group_size=3, window=10,
              measurement="gaussian", sigma_trans=0.1, sigma_rot_deg=2.0)
    plain = inject(gr, OutlierSpec(**kw))
    x2 = plain.mahalanobis_sq()[plain.is_outlier]
    assert np.mean(x2 < thr) > 0.1  # without rejection many outliers are consistent
    out = inject(gr, OutlierSpec(**kw, reject_consistent=True))
    assert out.n_outliers == 300
    x2 = out.mahalanobis_sq()[out.is_outlier]
    assert np.all(x2 >= thr)
    if model == "local-group":  # groups survive rejection intact
        new = _new(gr, out)
        for s in range(0, 300, 3):
            assert np.all(np.diff(new["edge_i"][s:s + 3]) == 1)
            assert np.all(new["measurements"][s:s + 3] == new["measurements"][s])
    again = inject(gr, OutlierSpec(**kw, reject_consistent=True))
    assert again.content_hash() == out.content_hash()


def test_reject_consistent_uses_reference(g2):
    """The test runs against the reference (here: the initial estimate)."""
    spec = OutlierSpec(count=100, seed=42, measurement="gaussian", reject_consistent=True,
                       reject_prob=0.5)
    out = inject(g2, spec, reference=g2.poses)
    x2 = out.mahalanobis_sq(g2.poses)[out.is_outlier]
    assert np.all(x2 >= stats.chi2.ppf(0.5, 3))


def test_reject_consistent_impossible():
    gr = _clustered(2, n=10)
    gr = gr.replace(ground_truth=lie.identity(2, 10), poses=lie.identity(2, 10))
    spec = OutlierSpec(count=5, measurement="gaussian", sigma_trans=0.0, sigma_rot_deg=0.0,
                       reject_consistent=True)
    with pytest.raises(ConfigError, match="reject_consistent"):
        inject(gr, spec)


# ----------------------------------------------------------------------------- errors
@pytest.mark.parametrize("kw, match", [
    (dict(ratio=1.0), "ratio"),
    (dict(ratio=-0.1), "ratio"),
    (dict(ratio=float("nan")), "ratio"),
    (dict(), "exactly one"),
    (dict(ratio=0.1, count=3), "exactly one"),
    (dict(count=-1), "count"),
    (dict(count=2.5), "count"),
    (dict(count=True), "count"),
    (dict(count=1, model="uniform"), "model"),
    (dict(count=1, measurement="cauchy"), "measurement"),
    (dict(count=1, window=1), "window"),
    (dict(count=1, group_size=0), "group_size"),
    (dict(count=1, information=[1, 2]), "information"),
    (dict(count=1, information="diag"), "information"),
    (dict(count=1, information=[1, 2, float("inf")]), "information"),
    (dict(count=1, seed=-1), "seed"),
    (dict(count=1, sigma_trans=-0.1), "sigma_trans"),
    (dict(count=1, reject_prob=1.0), "reject_prob"),
])
def test_invalid_spec(kw, match):
    with pytest.raises(ConfigError, match=match):
        OutlierSpec(**kw)


@pytest.mark.parametrize("info", [[1, -2, 3], [1, 2, 0, 3, 0, 1]])  # 2nd: |I01| > sqrt(I00 I11)
def test_non_pd_information(g2, info):
    with pytest.raises(ConfigError, match="positive definite"):
        inject(g2, OutlierSpec(count=1, information=info))


def test_information_size_must_fit_dimension(g2, g3):
    with pytest.raises(ConfigError, match="3D graph needs 6"):
        inject(g3, OutlierSpec(count=1, information=[1, 2, 3]))
    with pytest.raises(ConfigError, match="2D graph needs 3"):
        inject(g2, OutlierSpec(count=1, information=[1.0] * 21))
    with pytest.raises(ConfigError):  # checked even when nothing is injected
        inject(g2, OutlierSpec(ratio=0.0, information=[1.0] * 21))


def test_graph_errors(g2):
    tiny = _chain(2, n=2, n_loops=0)
    with pytest.raises(ConfigError, match="at least 3"):
        inject(tiny, OutlierSpec(count=1))
    assert inject(tiny, OutlierSpec(count=0)).n_edges == tiny.n_edges
    small = _chain(2, n=8, n_loops=1)
    with pytest.raises(ConfigError, match="runs of 7"):
        inject(small, OutlierSpec(count=7, model="group", group_size=7))
    inject(small, OutlierSpec(count=6, model="group", group_size=6))  # 8 = 6 + 2 fits
    bare = g2.replace(edge_i=g2.edge_i[:0], edge_j=g2.edge_j[:0],
                      measurements=g2.measurements[:0], information=g2.information[:0],
                      kind=g2.kind[:0], is_outlier=g2.is_outlier[:0])
    with pytest.raises(ConfigError, match="copy information"):
        inject(bare, OutlierSpec(count=1))
    assert inject(bare, OutlierSpec(count=1, information=[1, 1, 1])).n_outliers == 1
    with pytest.raises(ConfigError, match="already holds"):
        inject(inject(g2, OutlierSpec(count=2)), OutlierSpec(count=2))
    with pytest.raises(ConfigError, match="reference"):
        inject(g2, OutlierSpec(count=2), reference=g2.poses[:-1])
    with pytest.raises(ConfigError, match="OutlierSpec"):
        inject(g2, {"count": 2})

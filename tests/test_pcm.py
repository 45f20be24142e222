"""PCM (rbench.robust.pcm): the consistency metric against a brute-force cycle composition, the
odometry covariance against finite differences, the clique solvers against enumeration,
inlier recovery on synthetic graphs, and ``pcm+<method>`` through the api and the CLI."""
import itertools

import numpy as np
import pytest

from rbench.numerics import lie
from rbench.robust import pcm
from rbench.errors import ConfigError
from rbench.graph.model import EdgeKind, PoseGraph

RNG = np.random.default_rng(7)


# ------------------------------------------------------------------------------ tiny graphs
def _random_pose(dim, rng, scale=2.0):
    if dim == 2:
        return np.array([*rng.uniform(-scale, scale, 2), rng.uniform(-np.pi, np.pi)])
    return np.concatenate([rng.uniform(-scale, scale, 3), lie.quat_normalize(rng.normal(size=4))])


def _random_info(d, rng):
    A = rng.normal(size=(d, d))
    return A @ A.T + d * np.eye(d)


def tiny_graph(dim, rng, n=7, loops=((0, 4), (5, 1), (2, 6), (3, 5), (6, 0), (1, 3)),
               reverse=()):
    """A chain of n poses with random odometry and information and loop closures with
    random (inconsistent) measurements, so every linearization point is generic.
    Odometry steps listed in ``reverse`` are stored as edges k+1 -> k."""
    d = lie.tangent_size(dim)
    ei, ej, Z, info = [], [], [], []
    for k in range(n - 1):
        z, om = _random_pose(dim, rng, 1.0), _random_info(d, rng)
        if k in reverse:       # the same edge seen from the other end
            A = lie.adjoint(dim, z)
            om = np.linalg.inv(A @ np.linalg.inv(om) @ A.T)
            z = lie.inverse(dim, z)
            ei.append(k + 1), ej.append(k)
        else:
            ei.append(k), ej.append(k + 1)
        Z.append(z), info.append(om)
    for i, j in loops:
        ei.append(i), ej.append(j), Z.append(_random_pose(dim, rng)), info.append(_random_info(d, rng))
    poses = np.array([_random_pose(dim, rng) for _ in range(n)])
    return PoseGraph.build(dim, np.arange(n), poses, ei, ej, np.array(Z), np.array(info))


def _odometry(graph):
    """Step k's measurement and covariance as stored (edge k -> k+1 or k+1 -> k)."""
    out = {}
    for e in np.flatnonzero(graph.kind == EdgeKind.ODOMETRY):
        k = min(graph.edge_i[e], graph.edge_j[e])
        out[int(k)] = (graph.measurements[e], np.linalg.inv(graph.information[e]),
                       bool(graph.edge_i[e] > graph.edge_j[e]))
    return out


def _path(odo, p, q):
    """Factors ``(Z, S, key, inverted)`` of the odometry from pose p to pose q, one per
    step, as a person would chain them."""
    steps = range(p, q) if q >= p else range(p - 1, q - 1, -1)
    out = []
    for k in steps:
        z, s, stored_backwards = odo[k]
        out.append((z, s, ("odo", k), stored_backwards == (q >= p)))
    return out


def brute_chi2(dim, factors):
    """``Log(E)^T S^-1 Log(E)`` of ``E`` = the product of ``factors``; ``S`` the
    first-order covariance of E's right perturbation: a factor ``Z Exp(v)`` at position k
    contributes ``Ad(suffix^-1) v``, an inverted one ``(Z Exp(v))^-1 = Exp(-v) Z^-1``
    contributes ``-Ad((Z^-1 suffix)^-1) v``; a noise variable met twice adds up."""
    mats = [lie.inverse(dim, z) if inv else z for z, _, _, inv in factors]
    E = lie.identity(dim)
    for m in mats:
        E = lie.compose(dim, E, m)
    J, cov = {}, {}
    for k, (z, s, key, inv) in enumerate(factors):
        suffix = lie.identity(dim)
        for m in mats[k + (0 if inv else 1):]:
            suffix = lie.compose(dim, suffix, m)
        jac = lie.adjoint(dim, lie.inverse(dim, suffix)) * (-1.0 if inv else 1.0)
        J[key] = J.get(key, 0.0) + jac
        cov[key] = s
    S = sum(J[k] @ cov[k] @ J[k].T for k in J)
    r = lie.log(dim, E)
    return float(r @ np.linalg.solve(S, r))


def _loops(graph):
    chain = pcm.odometry_chain(graph)
    idx = np.flatnonzero(graph.loop_mask)
    lc = pcm.Loops.make(chain, graph.edge_i[idx], graph.edge_j[idx], graph.measurements[idx],
                        np.linalg.inv(graph.information[idx]))
    return chain, lc, idx


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("reverse", [(), (1, 4)])
def test_pairwise_metric_equals_brute_force(dim, reverse):
    """Every ordered pair of loop closures of a tiny graph, including nested, crossing and
    overlapping cycles and loop closures pointing backwards: the vectorized chi2 equals
    the explicit per-pair composition to 1e-9 (relative)."""
    g = tiny_graph(dim, np.random.default_rng(dim), reverse=reverse)
    chain, lc, idx = _loops(g)
    odo = _odometry(g)
    a, b = np.array([(p, q) for p in range(idx.size) for q in range(idx.size) if p != q]).T
    full = pcm.pair_chi2(chain, lc, np.arange(idx.size), np.arange(idx.size))
    fast = full[a, b]
    for k in range(a.size):
        ea, eb = idx[a[k]], idx[b[k]]
        ia, ja, ib, jb = g.edge_i[ea], g.edge_j[ea], g.edge_i[eb], g.edge_j[eb]
        factors = ([(g.measurements[ea], np.linalg.inv(g.information[ea]), "a", False)]
                   + _path(odo, ja, jb)
                   + [(g.measurements[eb], np.linalg.inv(g.information[eb]), "b", True)]
                   + _path(odo, ib, ia))
        assert fast[k] == pytest.approx(brute_chi2(dim, factors), rel=1e-9)


def test_consistency_graph_tiles_agree_with_the_full_matrix(monkeypatch):
    """Tiles of a few rows and columns (forced small) assemble the same adjacency as
    thresholding every pair at once; pairs a < b decide."""
    g = tiny_graph(3, np.random.default_rng(4), n=9,
                   loops=[(i, j) for i in range(9) for j in range(9) if abs(i - j) > 1][:30])
    chain, lc, idx = _loops(g)
    full = pcm.pair_chi2(chain, lc, np.arange(idx.size), np.arange(idx.size))
    thr = float(np.median(full))
    want = np.triu(full <= thr, 1)
    monkeypatch.setattr(pcm, "CHUNK_ELEMENTS", 3 * 21)
    got = pcm.consistency_graph(chain, lc, thr, rows_per_tile=3)
    np.testing.assert_array_equal(got, want | want.T)


@pytest.mark.parametrize("dim", [2, 3])
def test_odometry_metric_equals_brute_force(dim):
    g = tiny_graph(dim, np.random.default_rng(10 + dim), reverse=(2,))
    chain, lc, idx = _loops(g)
    odo = _odometry(g)
    fast = pcm.odometry_chi2(chain, lc)
    for k, e in enumerate(idx):
        factors = ([(g.measurements[e], np.linalg.inv(g.information[e]), "z", True)]
                   + _path(odo, g.edge_i[e], g.edge_j[e]))
        assert fast[k] == pytest.approx(brute_chi2(dim, factors), rel=1e-9)


@pytest.mark.parametrize("dim", [2, 3])
def test_chain_covariance_matches_finite_differences(dim):
    """The covariance of ``T_ij = X_i^-1 X_j`` read from the cumulative sums equals
    ``sum_m J_m S_m J_m^T`` with ``J_m`` the central-difference Jacobian of
    ``Log(T_ij^-1 T_ij(xi))`` in odometry step m's noise."""
    g = tiny_graph(dim, np.random.default_rng(20 + dim), n=6, loops=())
    chain = pcm.odometry_chain(g)
    odo = _odometry(g)
    d, h = lie.tangent_size(dim), 1e-6
    for i, j in ((0, 5), (4, 1), (2, 3)):
        T0 = lie.between(dim, chain.X[i], chain.X[j])
        Adj = lie.adjoint(dim, lie.inverse(dim, chain.X[j]))
        fast = Adj @ chain.path(np.array([i]), np.array([j]))[0] @ Adj.T

        def rel(k, xi):
            T = lie.identity(dim)
            for m in range(min(i, j), max(i, j)):
                z, _, back = odo[m]
                z = lie.inverse(dim, z) if back else z
                T = lie.compose(dim, T, lie.compose(dim, z, lie.exp(dim, xi if m == k else 0 * xi)))
            return T if j > i else lie.inverse(dim, T)

        S = np.zeros((d, d))
        for m in range(min(i, j), max(i, j)):
            _, s, back = odo[m]
            if back:       # the stored edge's noise, seen forwards
                z = lie.inverse(dim, odo[m][0])
                A = lie.adjoint(dim, odo[m][0])
                s = A @ s @ A.T
            J = np.column_stack([
                (lie.log(dim, lie.between(dim, T0, rel(m, h * e)))
                 - lie.log(dim, lie.between(dim, T0, rel(m, -h * e)))) / (2 * h)
                for e in np.eye(d)])
            S += J @ s @ J.T
        np.testing.assert_allclose(fast, S, rtol=1e-6, atol=1e-9)


def test_reversed_odometry_edges_give_the_same_chain():
    fwd = tiny_graph(3, np.random.default_rng(5), loops=())
    rev = tiny_graph(3, np.random.default_rng(5), loops=(), reverse=(0, 3))
    a, b = pcm.odometry_chain(fwd), pcm.odometry_chain(rev)
    np.testing.assert_allclose(lie.to_matrix(3, a.X), lie.to_matrix(3, b.X), atol=1e-12)
    np.testing.assert_allclose(a.C, b.C, rtol=1e-9, atol=1e-12)


def test_broken_chain_is_an_error_naming_the_gap():
    g = tiny_graph(2, np.random.default_rng(3))
    keep = ~((g.kind == EdgeKind.ODOMETRY) & (g.edge_i == 3))
    cut = g.replace(edge_i=g.edge_i[keep], edge_j=g.edge_j[keep],
                    measurements=g.measurements[keep], information=g.information[keep],
                    kind=g.kind[keep], is_outlier=g.is_outlier[keep])
    with pytest.raises(ConfigError, match="broken.*3-4"):
        pcm.run(cut)


# ------------------------------------------------------------------------------ cliques
def _is_clique(adj, members):
    sub = adj[np.ix_(members, members)]
    return bool(np.all(sub | np.eye(len(members), dtype=bool)))


def _brute_max_clique(adj):
    n = adj.shape[0]
    for size in range(n, 0, -1):
        for c in itertools.combinations(range(n), size):
            if _is_clique(adj, list(c)):
                return size
    return 0


def _random_adj(n, p, rng):
    a = np.triu(rng.random((n, n)) < p, 1)
    return a | a.T


@pytest.mark.parametrize("seed", range(12))
def test_exact_clique_is_maximum_and_heuristic_is_a_clique(seed):
    rng = np.random.default_rng(seed)
    adj = _random_adj(int(rng.integers(5, 13)), float(rng.uniform(0.3, 0.9)), rng)
    exact = pcm.clique_exact(adj)
    assert _is_clique(adj, exact) and exact.size == _brute_max_clique(adj)
    heur, proven = pcm.clique_heuristic(adj)
    assert _is_clique(adj, heur) and heur.size <= exact.size
    if proven:
        assert heur.size == exact.size


@pytest.mark.parametrize("seed", range(6))
def test_heuristic_finds_a_planted_clique(seed):
    """Easy cases, as PCM's graphs are: a planted clique among sparse random edges."""
    rng = np.random.default_rng(100 + seed)
    n = 60
    adj = _random_adj(n, 0.1, rng)
    planted = rng.choice(n, 25, replace=False)
    adj[np.ix_(planted, planted)] = True
    np.fill_diagonal(adj, False)
    heur, _ = pcm.clique_heuristic(adj)
    np.testing.assert_array_equal(heur, np.sort(planted))
    np.testing.assert_array_equal(pcm.clique_exact(adj), np.sort(planted))
    for mode in pcm.CLIQUE_MODES:
        members, _, _ = pcm.max_clique(adj, mode)
        np.testing.assert_array_equal(members, np.sort(planted))


def test_empty_and_single_vertex_graphs():
    for n in (0, 1):
        members, _, proven = pcm.max_clique(np.zeros((n, n), bool))
        assert members.size == n and proven


def test_bad_parameters_are_clear_errors():
    with pytest.raises(ConfigError, match="pcm_prob"):
        pcm.PcmParams(prob=1.5)
    with pytest.raises(ConfigError, match="clique"):
        pcm.PcmParams(clique="fast")


# ------------------------------------------------------------------------------ recovery
SYNTH = {2: "synthetic:manhattan2d?n_poses=200&seed=3", 3: "synthetic:grid3d?nx=5&ny=5&nz=4&seed=1"}


def _corrupted(dim, ratio, seed=1):
    from rbench.graph import registry
    from rbench.graph.outliers import OutlierSpec, inject

    return inject(registry.load_dataset(SYNTH[dim]), OutlierSpec(ratio=ratio, seed=seed))


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("ratio", [0.3, 0.7])
def test_pcm_recovers_the_inlier_set(dim, ratio):
    """Random outliers on small synthetic worlds (2D: 75 true loop closures, 3D: 136):
    PCM keeps every true loop closure and no outlier; so does its pairwise step and
    clique alone, without the odometry check."""
    g = _corrupted(dim, ratio)
    res = pcm.run(g)
    loops = g.loop_mask
    assert np.all(res.keep[loops & ~g.is_outlier]) and not np.any(res.keep[g.is_outlier])
    assert res.rejected == g.n_outliers and res.clique_proven
    chain, lc, idx = _loops(g)
    adj = pcm.consistency_graph(chain, lc, pcm.PcmParams().thresholds(dim + 1 if dim == 2 else 6)[1])
    for mode in pcm.CLIQUE_MODES:
        members, _, _ = pcm.max_clique(adj, mode)
        np.testing.assert_array_equal(idx[members], np.flatnonzero(loops & ~g.is_outlier))


def _spec(method, adapter="numpy", ratio=0.3, dataset=SYNTH[2], **kw):
    from rbench import api
    from rbench.robust.methods import MethodSpec
    from rbench.graph.outliers import OutlierSpec

    return api.RunSpec(dataset=dataset, adapter=adapter, method=MethodSpec.parse(method, **kw),
                       outliers=None if ratio is None else OutlierSpec(ratio=ratio, seed=1))


@pytest.mark.parametrize("adapter", ["numpy", "gtsam"])
def test_pcm_l2_reaches_the_clean_optimum_where_l2_does_not(adapter):
    from rbench import api

    clean = api.run(_spec("l2", adapter, ratio=None)).record
    plain = api.run(_spec("l2", adapter)).record
    pre = api.run(_spec("pcm+l2", adapter)).record
    assert pre.ok and pre.method == "pcm+l2"
    assert pre.ate_trans_m == pytest.approx(clean.ate_trans_m, rel=1e-3)
    assert plain.ate_trans_m > 10 * clean.ate_trans_m
    assert (pre.precision, pre.recall, pre.prefilter_rejected) == (1.0, 1.0, pre.outliers)


def _available(name):
    import os

    from rbench.solve.interface import discover

    la = discover().get(name)
    av = la.obj.available() if la is not None and la.obj is not None else None
    if av is None or not av.ok:
        if name != "ceres" or os.environ.get("RBENCH_REQUIRE_CERES") == "1":
            pytest.fail(f"{name} unavailable: {av.reason if av else 'not installed'}")
        pytest.skip(f"{name} unavailable")


@pytest.mark.parametrize("adapter", ["numpy", "gtsam", "g2o", "ceres"])
def test_pcm_gnc_tls_runs_on_every_adapter(adapter):
    """Record: PCM's time apart from the solver's (and inside the total), its rejections;
    weights over the whole graph, 0 where PCM rejected."""
    from rbench import api

    _available(adapter)
    out = api.run(_spec("pcm+gnc-tls", adapter, ratio=0.5, dataset=SYNTH[3]))
    rec = out.record
    assert rec.ok, rec.message
    # PCM keeps every true loop closure and one outlier of 136, which GNC-TLS rejects
    # (with one inlier: precision 136/137)
    assert rec.method == "pcm+gnc-tls" and rec.prefilter_rejected == rec.outliers - 1
    assert 0 < rec.prefilter_time_s < rec.total_time_s
    assert rec.extra["pcm_clique_size"] == rec.loop_closures - rec.outliers + 1
    assert rec.recall == 1.0 and rec.precision > 0.99
    w = out.result.weights
    assert w.shape == (out.graph.n_edges,) and np.all(w[out.graph.is_outlier] == 0)
    plain = api.run(_spec("gnc-tls", adapter, ratio=0.5, dataset=SYNTH[3])).record
    assert plain.prefilter_time_s is None and plain.prefilter_rejected is None


def test_methods_specs_and_matrix():
    from rbench import api
    from rbench.robust.methods import MethodSpec

    m = MethodSpec.parse("pcm+gnc-tls", pcm_prob=0.999, pcm_clique="exact")
    assert m.label == "pcm+gnc-tls" and m.inner == MethodSpec.parse("gnc-tls")
    assert MethodSpec.from_dict(m.to_dict()) == m
    assert "prefilter" not in MethodSpec.parse("gnc-tls").to_dict()    # old hashes kept
    with pytest.raises(ConfigError, match="pcm_prob apply to pcm\\+ methods only"):
        MethodSpec.parse("gnc-tls", pcm_prob=0.9)
    with pytest.raises(ConfigError, match="unknown pre-filter 'xyz'"):
        MethodSpec.parse("xyz+l2")
    table = api.methods_matrix()
    for name in ("pcm+l2", "pcm+huber", "pcm+dcs", "pcm+gnc-tls"):
        assert table[name] == table[name[4:]]


# ------------------------------------------------------------------------------ CLI, sweep, store
def _cli(*args):
    from click.testing import CliRunner

    from rbench.cli import main

    return CliRunner().invoke(main, list(args))


def test_cli_run_pcm_dcs_and_bad_parameters():
    import json

    r = _cli("run", "--dataset", SYNTH[2], "--outliers", "0.3", "--method", "pcm+dcs",
             "--pcm-prob", "0.9999", "--json")
    assert r.exit_code == 0, r.output
    rec = json.loads(r.stdout)
    assert rec["method"] == "pcm+dcs" and rec["prefilter_rejected"] == rec["outliers"]
    assert rec["spec"]["method"]["pcm_prob"] == 0.9999
    for bad, msg in ((["--method", "pcm+dcs", "--pcm-prob", "1.5"], "--pcm-prob must be"),
                     (["--method", "dcs", "--pcm-prob", "0.9"], "pcm+ methods only"),
                     (["--method", "pcm+dcss"], "unknown method 'dcss'")):
        r = _cli("run", "--dataset", SYNTH[2], *bad)
        assert r.exit_code == 1 and msg in r.output, r.output
    r = _cli("methods", "--pcm")
    assert r.exit_code == 0 and "pcm+gnc-tls" in r.output


def test_sweep_methods_take_pcm_parameters(tmp_path):
    from rbench import sweep

    p = tmp_path / "s.toml"
    p.write_text(f'datasets = ["{SYNTH[2]}"]\n[outliers]\nratio = 0.3\n'
                 '[[methods]]\nname = "pcm+gnc-tls"\npcm_prob = [0.999, 0.99999]\n'
                 'pcm_clique = "heuristic"\n')
    runs = sweep.load(str(p)).runs
    assert sorted(r.method.pcm_prob for r in runs) == [0.999, 0.99999]
    assert {(r.method.label, r.method.pcm_clique) for r in runs} == {("pcm+gnc-tls", "heuristic")}
    p.write_text(f'datasets = ["{SYNTH[2]}"]\n[[methods]]\nname = "pcm+l2"\npcm_odom_prob = 2\n')
    with pytest.raises(ConfigError, match="pcm_odom_prob must be"):
        sweep.load(str(p))


def test_store_migrates_an_old_schema(tmp_path):
    """A store written before the pre-filter fields (schema version 1) opens: the columns
    are added, old rows read back with None."""
    import sqlite3

    from rbench import api, store

    rec = api.run(_spec("pcm+l2")).record
    old = rec.to_dict()
    for f in ("prefilter_time_s", "prefilter_rejected"):
        del old[f]
    path = tmp_path / "rbench.sqlite"
    with store.Store(path) as s:
        key = s.put(rec)
    with sqlite3.connect(path) as c:          # as rbench left it before the new fields
        for f in ("prefilter_time_s", "prefilter_rejected"):
            c.execute(f"ALTER TABLE runs DROP COLUMN {f}")
        c.execute("UPDATE runs SET record_json = ?", (store.canonical_json(old),))
        c.execute("PRAGMA user_version = 1")
    with store.Store(path) as s:
        assert s.user_version == store.schema_version() >= 2
        got = s.get(key)
        assert got.prefilter_time_s is None and got.prefilter_rejected is None
        assert got.ate_trans_m == rec.ate_trans_m
        s.put(rec, key="new")
        assert s.dataframe().set_index("key").loc["new", "prefilter_rejected"] == rec.prefilter_rejected

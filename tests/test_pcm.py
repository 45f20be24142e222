"""PCM (rbench.pcm): the consistency metric against a brute-force cycle composition, the
odometry covariance against finite differences, the clique solvers against enumeration,
inlier recovery on synthetic graphs, and ``pcm+<method>`` through the api and the CLI."""
import itertools

import numpy as np
import pytest

from rbench import lie, pcm
from rbench.errors import ConfigError
from rbench.model import EdgeKind, PoseGraph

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
    fast = pcm.pair_chi2(chain, lc, a, b)
    for k in range(a.size):
        ea, eb = idx[a[k]], idx[b[k]]
        ia, ja, ib, jb = g.edge_i[ea], g.edge_j[ea], g.edge_i[eb], g.edge_j[eb]
        factors = ([(g.measurements[ea], np.linalg.inv(g.information[ea]), "a", False)]
                   + _path(odo, ja, jb)
                   + [(g.measurements[eb], np.linalg.inv(g.information[eb]), "b", True)]
                   + _path(odo, ib, ia))
        assert fast[k] == pytest.approx(brute_chi2(dim, factors), rel=1e-9)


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
    with pytest.raises(ConfigError, match="pair_prob"):
        pcm.PcmParams(pair_prob=1.5)
    with pytest.raises(ConfigError, match="clique"):
        pcm.PcmParams(clique="fast")

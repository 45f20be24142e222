"""Tests of rbench.numerics.linsolve (the SPD normal-equations solver).

The systems have the block pattern of real pose graphs (M3500: 2D, 10 500 unknowns;
sphere2500: 3D, 15 000 unknowns) with random values: ``H = J^T J`` for a whitened random
Jacobian with one ``d x d`` block per edge end, plus the identity on the first pose (gauge).
They are built here, from the edge lists only, so that the tests do not depend on the
engine's linearization.

CHOLMOD tests skip when ``sksparse`` is not installed -- except with
``RBENCH_REQUIRE_CHOLMOD=1`` (CI), where a missing CHOLMOD is a failure.
"""
from __future__ import annotations

import os

import numpy as np
import pytest
import scipy.sparse as sp

from rbench.numerics import linsolve
from rbench.errors import ConfigError, RbenchError
from rbench.numerics.linsolve import NotPositiveDefinite, SPDSolver, available_backends

HAVE_CHOLMOD = "cholmod" in available_backends()
needs_cholmod = pytest.mark.skipif(
    not HAVE_CHOLMOD, reason="CHOLMOD (sksparse.cholmod) is not installed: "
    + linsolve.CHOLMOD_INSTALL_HINT)
ALL = [pytest.param("cholmod", marks=needs_cholmod), "scipy"]


def normal_equations(edge_i, edge_j, n_poses: int, d: int, seed: int = 0,
                     damping: float = 0.0) -> tuple[sp.csc_matrix, np.ndarray]:
    """A pose-graph-shaped SPD system ``(H, b)``; ``H`` full symmetric CSC, sorted."""
    rng = np.random.default_rng(seed)
    ei = np.asarray(edge_i, np.int64)
    ej = np.asarray(edge_j, np.int64)
    m = ei.size
    q, _ = np.linalg.qr(rng.standard_normal((m, d, d)))
    a_i = -q + 0.1 * rng.standard_normal((m, d, d))             # ~ -R^T (rotation-like)
    a_j = np.eye(d) + 0.1 * rng.standard_normal((m, d, d))      # ~ I
    sqrt_info = (np.tril(0.3 * rng.standard_normal((m, d, d)), -1)
                 + np.eye(d) * rng.uniform(1.0, 10.0, (m, 1, d)))
    a_i = np.einsum("mba,mbc->mac", sqrt_info, a_i)
    a_j = np.einsum("mba,mbc->mac", sqrt_info, a_j)
    rows = np.broadcast_to((np.arange(m)[:, None] * d + np.arange(d))[:, :, None], (m, d, d))
    cols_i = np.broadcast_to(ei[:, None, None] * d + np.arange(d), (m, d, d))
    cols_j = np.broadcast_to(ej[:, None, None] * d + np.arange(d), (m, d, d))
    n = n_poses * d
    J = sp.coo_matrix((np.concatenate([a_i.ravel(), a_j.ravel()]),
                       (np.concatenate([rows.ravel(), rows.ravel()]),
                        np.concatenate([cols_i.ravel(), cols_j.ravel()]))),
                      shape=(m * d, n)).tocsr()
    H = (J.T @ J).tocsc()
    extra = np.zeros(n)
    extra[:d] = 1.0                                             # prior on pose 0
    if damping:
        extra += damping * H.diagonal()
    H = (H + sp.diags(extra, format="csc")).tocsc()
    H.sort_indices()
    return H, rng.standard_normal(n)


@pytest.fixture(scope="module")
def m3500(data_dir):
    from rbench.graph import io
    g = io.load(data_dir / "M3500.g2o")
    return g.edge_i, g.edge_j, len(g.ids), 3


@pytest.fixture(scope="module")
def sphere2500(data_dir):
    from rbench.graph import registry
    g = registry.load_dataset("sphere2500")
    return g.edge_i, g.edge_j, len(g.ids), 6


def small_graph(n_poses=60, d=3, seed=0):
    """Odometry chain + random loop closures (no datasets needed)."""
    rng = np.random.default_rng(seed)
    ei = np.arange(n_poses - 1)
    ej = ei + 1
    li = rng.integers(0, n_poses - 5, 40)
    lj = li + rng.integers(3, 5, 40)
    return np.r_[ei, li], np.r_[ej, lj], n_poses, d


def rel_residual(H, x, b):
    return np.linalg.norm(H @ x - b) / np.linalg.norm(b)


# --------------------------------------------------------------------------- availability
def test_cholmod_required_in_ci():
    """CI sets RBENCH_REQUIRE_CHOLMOD=1: there a missing CHOLMOD must fail, not skip."""
    if os.environ.get("RBENCH_REQUIRE_CHOLMOD") != "1":
        pytest.skip("RBENCH_REQUIRE_CHOLMOD is not 1")
    assert HAVE_CHOLMOD, "CHOLMOD is required (RBENCH_REQUIRE_CHOLMOD=1) but sksparse.cholmod " \
                         "does not import: " + linsolve.CHOLMOD_INSTALL_HINT


def test_available_backends_and_auto():
    avail = available_backends()
    assert "scipy" in avail and set(avail) <= set(linsolve.BACKENDS)
    assert SPDSolver().backend == ("cholmod" if HAVE_CHOLMOD else "scipy")
    assert SPDSolver("auto").backend == avail[0]


def test_unknown_backend_is_config_error():
    with pytest.raises(ConfigError, match="unknown linear-solver backend 'mumps'"):
        SPDSolver("mumps")
    with pytest.raises(ConfigError, match="unknown ordering"):
        SPDSolver("scipy", ordering="nope")
    with pytest.raises(ConfigError, match="unknown CHOLMOD mode"):
        SPDSolver("scipy", mode="nope")


def test_unavailable_cholmod_is_config_error_with_install_hint(monkeypatch):
    monkeypatch.setattr(linsolve, "_cholmod", lambda: None)
    assert linsolve.available_backends() == ["scipy"]
    assert SPDSolver().backend == "scipy"
    with pytest.raises(ConfigError, match="scikit-sparse==0.4.16"):
        SPDSolver("cholmod")


# --------------------------------------------------------------------------- accuracy
@pytest.mark.parametrize("backend", ALL)
def test_small_system(backend):
    H, b = normal_equations(*small_graph())
    s = SPDSolver(backend)
    x = s.solve(H, b)
    assert x.shape == b.shape and x.dtype == np.float64
    assert rel_residual(H, x, b) < 1e-10
    np.testing.assert_allclose(x, np.linalg.solve(H.toarray(), b), rtol=1e-8, atol=1e-10)
    B = np.stack([b, 2 * b + 1], axis=1)                       # several right-hand sides
    X = s.solve(H, B)
    assert X.shape == B.shape and rel_residual(H, X, B) < 1e-10


@pytest.mark.shared_data
@pytest.mark.parametrize("backend", ALL)
@pytest.mark.parametrize("graph", ["m3500", "sphere2500"])
def test_pose_graph_systems(backend, graph, request):
    g = request.getfixturevalue(graph)
    H, b = normal_equations(*g)
    assert H.shape == (g[2] * g[3],) * 2
    s = SPDSolver(backend)
    assert rel_residual(H, s.solve(H, b), b) < 1e-10
    Hd, _ = normal_equations(*g, seed=1, damping=1e-3)         # LM-damped, same pattern
    assert rel_residual(Hd, s.solve(Hd, b), b) < 1e-10


@pytest.mark.shared_data
@needs_cholmod
@pytest.mark.parametrize("graph", ["m3500", "sphere2500"])
def test_cholmod_scipy_agree(graph, request):
    H, b = normal_equations(*request.getfixturevalue(graph))
    xc = SPDSolver("cholmod").solve(H, b)
    xs = SPDSolver("scipy").solve(H, b)
    assert np.linalg.norm(xc - xs) <= 1e-8 * np.linalg.norm(xs)


@needs_cholmod
@pytest.mark.parametrize("mode", ["auto", "simplicial", "supernodal"])
@pytest.mark.parametrize("ordering", ["default", "amd", "metis", "nesdis", "natural"])
def test_cholmod_modes_and_orderings(mode, ordering):
    H, b = normal_equations(*small_graph(d=6))
    s = SPDSolver("cholmod", mode=mode, ordering=ordering)
    assert rel_residual(H, s.solve(H, b), b) < 1e-10


@pytest.mark.parametrize("ordering", ["default", "mmd_ata", "colamd", "natural"])
def test_scipy_orderings(ordering):
    H, b = normal_equations(*small_graph())
    s = SPDSolver("scipy", ordering=ordering)
    for seed in (0, 1):                       # first call (analysis) and re-use path
        H, b = normal_equations(*small_graph(), seed=seed)
        assert rel_residual(H, s.solve(H, b), b) < 1e-10


def test_input_conversion():
    H, b = normal_equations(*small_graph())
    s = SPDSolver("scipy")
    x = s.solve(H.tocsr(), list(b))            # CSR and a list are converted
    assert rel_residual(H, x, b) < 1e-10
    with pytest.raises(ValueError, match="right-hand side"):
        s.solve(H, b[:-1])
    with pytest.raises(TypeError):
        s.solve(H.toarray(), b)


# --------------------------------------------------------------------------- symbolic reuse
def _drop_edges(g, k):
    ei, ej, n, d = g
    return ei[:-k], ej[:-k], n, d


@pytest.mark.parametrize("backend", ALL)
def test_symbolic_analysis_is_reused(backend):
    g = small_graph(n_poses=200, d=6)
    s = SPDSolver(backend)
    for seed in range(3):                      # same pattern, different values
        H, b = normal_equations(*g, seed=seed)
        assert rel_residual(H, s.solve(H, b), b) < 1e-10
    assert s.stats["analyze_calls"] == 1
    assert s.stats["factor_calls"] == 3 and s.stats["solve_calls"] == 3
    H2, b2 = normal_equations(*_drop_edges(g, 10))   # pattern shrinks: loop closures gone
    assert H2.nnz < H.nnz
    assert rel_residual(H2, s.solve(H2, b2), b2) < 1e-10
    assert s.stats["analyze_calls"] == 2 and s.stats["factor_calls"] == 4
    for key in ("analyze_seconds", "factor_seconds", "solve_seconds"):
        assert s.stats[key] > 0.0


@pytest.mark.parametrize("backend", ALL)
def test_in_place_value_change_is_refactored(backend):
    """The engine overwrites H.data (LM damping) and calls again with the same object."""
    H, b = normal_equations(*small_graph())
    s = SPDSolver(backend)
    x0 = s.solve(H, b)
    H.data[H.indices == np.repeat(np.arange(H.shape[0]), np.diff(H.indptr))] += 5.0
    x1 = s.solve(H, b)
    assert rel_residual(H, x1, b) < 1e-10 and not np.allclose(x0, x1)
    assert s.stats["analyze_calls"] == 1


@pytest.mark.parametrize("backend", ALL)
def test_factor_only(backend):
    H, b = normal_equations(*small_graph(n_poses=200))
    s = SPDSolver(backend)
    t = s.factor_only(H)
    assert isinstance(t, float) and t > 0.0
    s.factor_only(H)
    assert s.stats["analyze_calls"] == 1
    assert rel_residual(H, s.solve(H, b), b) < 1e-10


# --------------------------------------------------------------------------- failures
def _indefinite(d=3):
    H, b = normal_equations(*small_graph(d=d))
    k = 7                                     # make column 7 violate positivity
    D = np.zeros(H.shape[0])
    D[k] = -1e3 * H.diagonal().max()
    return (H + sp.diags(D, format="csc")).tocsc(), b, k


@pytest.mark.parametrize("backend", ALL)
def test_not_positive_definite(backend):
    H, b, k = _indefinite()
    s = SPDSolver(backend)
    with pytest.raises(NotPositiveDefinite) as ei:
        s.solve(H, b)
    assert isinstance(ei.value, RbenchError)
    assert ei.value.backend == backend
    assert ei.value.column in (None, k)


@needs_cholmod
@pytest.mark.parametrize("mode", ["auto", "simplicial", "supernodal"])
def test_cholmod_not_positive_definite_all_modes(mode):
    for d in (3, 6):
        H, b, k = _indefinite(d)
        with pytest.raises(NotPositiveDefinite):
            SPDSolver("cholmod", mode=mode).solve(H, b)


@pytest.mark.parametrize("backend", ALL)
def test_recovers_after_not_positive_definite(backend):
    """LM raises the damping and retries with the same pattern: that must work."""
    H, b, k = _indefinite()
    s = SPDSolver(backend)
    with pytest.raises(NotPositiveDefinite):
        s.solve(H, b)
    with pytest.raises(NotPositiveDefinite):
        s.solve(H, b)                          # also on the re-use path
    assert s.stats["analyze_calls"] == 1       # the ordering survives a failed factorization
    Hd = (H + sp.diags(np.full(H.shape[0], 2e3 * abs(H.diagonal()).max()), format="csc")).tocsc()
    Hd.sort_indices()
    assert rel_residual(Hd, s.solve(Hd, b), b) < 1e-10


def test_not_positive_definite_is_picklable():
    import pickle
    e = pickle.loads(pickle.dumps(NotPositiveDefinite("boom", 3, "scipy")))
    assert (e.message, e.column, e.backend) == ("boom", 3, "scipy") and "column 3" in str(e)


# ------------------------------------------------------------------ conjugate gradients
def test_pcg_solves_to_the_factored_answer_or_says_it_did_not():
    """linsolve.pcg: every right-hand side at once, to the factored solve's answer with a
    block-diagonal preconditioner; None (never a half-converged x) within too few
    iterations, and at once with none allowed."""
    H, b = normal_equations(*small_graph())
    B = np.stack([b, 2 * b + 1], axis=1)
    k = 3                                      # small_graph's block size (d)
    blk = np.arange(H.shape[0]) // k
    Hc = H.tocoo()
    on = blk[Hc.row] == blk[Hc.col]
    P = sp.csc_matrix((Hc.data[on], (Hc.row[on], Hc.col[on])), shape=H.shape)
    P.sort_indices()
    x = linsolve.pcg(H.tocsc(), B, SPDSolver("auto"), P, rtol=1e-12, maxiter=10 * H.shape[0])
    assert x is not None and x.shape == B.shape
    np.testing.assert_allclose(x, SPDSolver("auto").solve(H, B), rtol=1e-8, atol=1e-10)
    assert linsolve.pcg(H.tocsc(), B, SPDSolver("auto"), P, rtol=1e-12, maxiter=1) is None
    assert linsolve.pcg(H.tocsc(), B, SPDSolver("auto"), P, maxiter=0) is None

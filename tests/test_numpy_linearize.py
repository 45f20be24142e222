"""NumPy engine: analytic Jacobians against finite differences, normal-equation assembly
against a dense reference."""
import numpy as np
import pytest

from adapters.numpy_irls.linearize import linearize, retract
from adapters.numpy_irls.normal_equations import assemble, build_pattern, free_index
from rbench.numerics import lie

RNG = np.random.default_rng(42)


def residuals(dim, X, ei, ej, Z):
    """The definition, r = Log(Z^-1 Xi^-1 Xj), straight from rbench.numerics.lie."""
    return lie.log(dim, lie.between(dim, Z, lie.between(dim, X[ei], X[ej])))


def random_problem(dim, n=7, noise=0.3, rng=RNG):
    d = lie.tangent_size(dim)
    if dim == 2:
        X = np.column_stack([rng.normal(size=(n, 2)) * 3, rng.uniform(-np.pi, np.pi, n)])
    else:
        X = np.column_stack([rng.normal(size=(n, 3)) * 3,
                             lie.quat_normalize(rng.normal(size=(n, 4)))])
    ei = np.r_[np.arange(n - 1), [0, 2, 1, 5]]
    ej = np.r_[np.arange(1, n), [3, 6, 5, 0]]
    Z = lie.compose(dim, lie.between(dim, X[ei], X[ej]),
                    lie.exp(dim, rng.normal(size=(ei.size, d)) * noise))
    A = rng.normal(size=(ei.size, d, d))
    info = A @ np.swapaxes(A, 1, 2) + d * np.eye(d)
    return X, ei, ej, Z, info


def numeric(dim, X, ei, ej, Z, k, end, h=1e-5, residual_fn=None):
    """Central differences of ``residual_fn`` (default: rbench's residual) under
    ``X Exp(delta)``; h = 1e-5 balances truncation against the ~1e-13 rounding of the
    residual (error ~1e-8)."""
    residual_fn = residuals if residual_fn is None else residual_fn
    d = lie.tangent_size(dim)
    v = (ei if end == "i" else ej)[k]
    out = np.empty((d, d))
    for c in range(d):
        dd = np.zeros((X.shape[0], d))
        dd[v, c] = h
        rp = residual_fn(dim, retract(dim, X, dd), ei, ej, Z)[k]
        rm = residual_fn(dim, retract(dim, X, -dd), ei, ej, Z)[k]
        out[:, c] = (rp - rm) / (2 * h)
    return out


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("noise", [1e-9, 1e-3, 0.3, 1.5, 2.9])
def test_jacobians_match_finite_differences(dim, noise):
    """Exact Jacobians of r = Log(Z^-1 Xi^-1 Xj), from tiny residuals (series branches)
    to rotations near pi."""
    X, ei, ej, Z, _ = random_problem(dim, noise=noise, rng=np.random.default_rng(1))
    r, Ji, Jj = linearize(dim, X, ei, ej, Z)
    np.testing.assert_allclose(r, residuals(dim, X, ei, ej, Z), atol=1e-14)
    for k in range(ei.size):
        np.testing.assert_allclose(Ji[k], numeric(dim, X, ei, ej, Z, k, "i"), atol=2e-7)
        np.testing.assert_allclose(Jj[k], numeric(dim, X, ei, ej, Z, k, "j"), atol=2e-7)


@pytest.mark.parametrize("dim", [2, 3])
def test_assembly_matches_dense(dim):
    X, ei, ej, Z, info = random_problem(dim, rng=np.random.default_rng(2))
    d = lie.tangent_size(dim)
    n = X.shape[0]
    w = RNG.uniform(0.1, 1.0, ei.size)
    w[3] = 0.0                                   # an inactive edge is left out
    fixed = np.array([0])
    var = free_index(n, fixed)
    active = np.flatnonzero(w > 0)
    p = build_pattern(var, ei, ej, active, d)
    r, Ji, Jj = linearize(dim, X, ei, ej, Z)
    W = w[active, None, None] * info[active]
    H, g = assemble(p, r[active], Ji[active], Jj[active], W)
    # dense reference over all poses, then drop the fixed one
    J = np.zeros((ei.size, d, n * d))
    for k in range(ei.size):
        J[k][:, ei[k] * d:(ei[k] + 1) * d] = Ji[k]
        J[k][:, ej[k] * d:(ej[k] + 1) * d] = Jj[k]
    Hd = np.einsum("kai,kab,kbj->ij", J, w[:, None, None] * info, J)
    gd = np.einsum("kai,kab,kb->i", J, w[:, None, None] * info, r)
    keep = np.arange(d, n * d)
    np.testing.assert_allclose(H.toarray(), Hd[np.ix_(keep, keep)], atol=1e-9)
    np.testing.assert_allclose(g, gd[keep], atol=1e-9)
    assert abs(H - H.T).max() < 1e-12
    # the pattern has no entries for the blocks only the inactive edge would create
    pi, pj = var[ei[3]], var[ej[3]]
    dense_pattern = H.toarray() != 0
    only3 = not any({ei[k], ej[k]} == {ei[3], ej[3]} for k in active)
    if only3 and pi >= 0 and pj >= 0:
        assert not dense_pattern[pi * d, pj * d]


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("drop", [[], [3], [7]])
def test_block_pattern_is_the_scalar_pattern(dim, drop):
    """H's pattern from its block pattern (every free vertex touched) is, array for array,
    the pattern from sorting every scalar entry; with a vertex no active edge touches
    (drop [7]: vertex 8's only edge) build_pattern sorts scalars, and still agrees."""
    from rbench.numerics import block_pattern as ne

    X, ei, ej, Z, info = random_problem(dim, n=9, rng=np.random.default_rng(5))
    d = lie.tangent_size(dim)
    var = free_index(X.shape[0], np.array([4]))
    active = np.setdiff1d(np.arange(ei.size), drop)
    p = build_pattern(var, ei, ej, active, d)
    vi, vj = var[ei[active]], var[ej[active]]
    A, B = np.stack([vi, vi, vj, vj], 1), np.stack([vi, vj, vi, vj], 1)
    ok = (A >= 0) & (B >= 0)
    ref = ne._scalar_pattern(A, B, ok, p.n_free, d)
    for got, want in zip((p.indptr, p.indices, p.slots, p.diag_slots), ref):
        np.testing.assert_array_equal(got, want)
    if 7 not in drop:   # every free vertex touched: the block builder, compared directly
        blk = ne._block_pattern(A, B, ok, p.n_free, d)
        for got, want in zip(blk, ref):
            np.testing.assert_array_equal(got, want)

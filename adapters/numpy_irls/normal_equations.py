"""Sparse normal equations ``H dx = -g`` assembled without a Python loop.

``H = sum_e [J_i J_j]^T W_e [J_i J_j]`` and ``g = sum_e [J_i J_j]^T W_e r_e`` with
``W_e = w_e Omega_e`` (IRLS weight times information).  The CSC sparsity pattern depends only
on which edges take part (the *active* edges: non-zero weight) and on which vertices are
fixed, so it is built once per active set -- including, for every entry of every per-edge
block, its slot in ``H.data`` -- and each iteration fills ``H.data`` with one
``np.bincount``.  Edges whose weight is exactly zero (TLS, Tukey beyond the threshold) are
left out of the pattern, so the cost per iteration follows the inlier graph.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import scipy.sparse as sp


@dataclasses.dataclass
class Pattern:
    """CSC structure of H for one active edge set."""

    n_free: int                 # free vertices
    d: int                      # tangent dimension
    indptr: np.ndarray
    indices: np.ndarray
    slots: np.ndarray           # (k, 4, d, d) position in H.data of each block entry; nnz = unused
    edges: np.ndarray           # (k,) edge indices in this pattern
    var_i: np.ndarray           # (k,) free-variable index of edge end i, -1 if fixed
    var_j: np.ndarray
    diag_slots: np.ndarray      # (n_free * d,) position of each diagonal entry

    @property
    def nnz(self) -> int:
        return int(self.indices.shape[0])


def free_index(n: int, fixed: np.ndarray) -> np.ndarray:
    """Variable index of each vertex (-1 for fixed vertices)."""
    idx = np.full(n, -1, np.int64)
    free = np.ones(n, bool)
    free[fixed] = False
    idx[free] = np.arange(int(free.sum()))
    return idx


def build_pattern(var: np.ndarray, edge_i, edge_j, edges: np.ndarray, d: int) -> Pattern:
    """Pattern of H for the edges ``edges`` (indices into edge_i/edge_j)."""
    n_free = int(var.max()) + 1 if var.size and var.max() >= 0 else 0
    vi, vj = var[edge_i[edges]], var[edge_j[edges]]
    # block (a, b) pairs: ii, ij, ji, jj; drop those touching fixed vertices
    A = np.stack([vi, vi, vj, vj], axis=1)        # (k, 4) block row
    B = np.stack([vi, vj, vi, vj], axis=1)        # (k, 4) block column
    ok = (A >= 0) & (B >= 0)
    # every block contributes d*d entries at (A*d + r, B*d + c)
    rr, cc = np.meshgrid(np.arange(d), np.arange(d), indexing="ij")
    rows = A[:, :, None, None] * d + rr            # (k, 4, d, d)
    cols = B[:, :, None, None] * d + cc
    # also the diagonal of every free variable (LM damping needs it, even if isolated)
    N = n_free * d
    flat_r = np.concatenate([rows[ok].ravel(), np.arange(N)])
    flat_c = np.concatenate([cols[ok].ravel(), np.arange(N)])
    key = flat_c.astype(np.int64) * N + flat_r           # CSC order: by column, then row
    uniq, inv = np.unique(key, return_inverse=True)
    col_of = uniq // N
    indptr = np.zeros(N + 1, np.int64)
    counts = np.bincount(col_of, minlength=N)
    indptr[1:] = np.cumsum(counts)
    indices = (uniq % N).astype(np.int32)
    # unused block entries (touching a fixed vertex) go to a spare bin past the end
    slots = np.full(rows.shape, uniq.shape[0], np.int64)
    nblk = int(ok.sum()) * d * d
    slots[ok] = inv[:nblk].reshape(-1, d, d)
    diag_slots = inv[nblk:]
    return Pattern(n_free, d, indptr.astype(np.int32), indices, slots, edges, vi, vj,
                   diag_slots)


def assemble(p: Pattern, r: np.ndarray | None, Ji: np.ndarray, Jj: np.ndarray, W: np.ndarray,
             Wr: np.ndarray | None = None):
    """``H`` (CSC, full symmetric) and ``g`` for the pattern's edges.

    ``r, Ji, Jj, W`` are already restricted to ``p.edges`` (same order).  ``Wr`` replaces
    ``W r`` in ``g = J^T W r`` when given (the switchable-constraints reduction needs a
    gradient that is not ``W r``)."""
    d = p.d
    WJi, WJj = W @ Ji, W @ Jj
    JiT, JjT = np.swapaxes(Ji, 1, 2), np.swapaxes(Jj, 1, 2)
    Hij = JiT @ WJj
    blocks = np.stack([JiT @ WJi, Hij, np.swapaxes(Hij, 1, 2), JjT @ WJj], axis=1)
    data = np.bincount(p.slots.ravel(), weights=blocks.ravel(), minlength=p.nnz + 1)[:p.nnz]
    if Wr is None:
        Wr = np.einsum("kab,kb->ka", W, r)
    gi = np.einsum("kba,kb->ka", Ji, Wr)
    gj = np.einsum("kba,kb->ka", Jj, Wr)
    N = p.n_free * d
    g = np.zeros(N)
    sel = p.var_i >= 0
    idx = (p.var_i[sel, None] * d + np.arange(d)).ravel()
    g += np.bincount(idx, weights=gi[sel].ravel(), minlength=N)
    sel = p.var_j >= 0
    idx = (p.var_j[sel, None] * d + np.arange(d)).ravel()
    g += np.bincount(idx, weights=gj[sel].ravel(), minlength=N)
    H = sp.csc_matrix((data, p.indices, p.indptr), shape=(N, N))
    return H, g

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

import numpy as np
import scipy.sparse as sp

from rbench.numerics.block_pattern import Pattern, build_pattern, free_index

__all__ = ["Pattern", "assemble", "build_pattern", "free_index"]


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
    H.has_sorted_indices = True       # by construction; spares the solver an O(nnz) check
    return H, g

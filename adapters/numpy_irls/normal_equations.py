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
    N = p.n_free * d
    # each edge's [[Hii, Hij], [Hji, Hjj]] = A^T W A with A = [J_i J_j]: two batched
    # products instead of five and a stack (2x faster; BENCHMARKS.md "Clean LM against GTSAM
    # used natively"); Hji is mirrored from Hij so that H is exactly symmetric
    A = np.concatenate([Ji, Jj], axis=2)                     # (k, d, 2d)
    He = np.swapaxes(A, 1, 2) @ (W @ A)                      # (k, 2d, 2d)
    He[:, d:, :d] = np.swapaxes(He[:, :d, d:], 1, 2)
    data = np.bincount(p.square_slots.ravel(), weights=He.ravel(),
                       minlength=p.nnz + 1)[:p.nnz]
    if Wr is None:
        Wr = np.einsum("kab,kb->ka", W, r)
    ge = np.einsum("kab,ka->kb", A, Wr)                      # [J_i J_j]^T W r, (k, 2d)
    g = np.bincount(p.row_slots.ravel(), weights=ge.ravel(), minlength=N + 1)[:N]
    H = sp.csc_matrix((data, p.indices, p.indptr), shape=(N, N))
    H.has_sorted_indices = True       # by construction; spares the solver an O(nnz) check
    return H, g

"""The CSC pattern of a block-sparse symmetric system over per-vertex unknowns, built once
per edge set, with each per-edge block entry's slot in ``H.data``: every solve then fills
``H.data`` with one ``np.bincount`` instead of building a sparse matrix.

``H = sum_e [blocks of edge e]`` where edge ``e = (i, j)`` adds the four ``d x d`` blocks
``(i, i), (i, j), (j, i), (j, j)``; blocks touching a fixed vertex are left out (their slot
is the spare bin ``nnz``), and every free vertex's diagonal block is in the pattern (LM
damping needs it even on a vertex no edge touches).  Used by the NumPy engine's normal
equations (:mod:`adapters.numpy_irls.normal_equations`) and by the chordal
initialization's linear stages (:mod:`rbench.init.chordal`).
"""
from __future__ import annotations

import dataclasses
import functools

import numpy as np

__all__ = ["Pattern", "build_pattern", "free_index"]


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

    @functools.cached_property
    def square_slots(self) -> np.ndarray:
        """``(k, 2d, 2d)``: :attr:`slots` laid out as each edge's ``[[ii, ij], [ji, jj]]``
        block matrix, for an assembly that forms ``[J_i J_j]^T W [J_i J_j]`` whole."""
        d, S = self.d, self.slots
        out = np.empty((S.shape[0], 2 * d, 2 * d), S.dtype)
        out[:, :d, :d], out[:, :d, d:], out[:, d:, :d], out[:, d:, d:] = S.transpose(1, 0, 2, 3)
        return out

    @functools.cached_property
    def row_slots(self) -> np.ndarray:
        """``(k, 2d)``: the rows of H (= entries of g) of each edge's ``[x_i, x_j]``;
        ``n_free * d`` (a spare bin) for a fixed end."""
        d, N = self.d, self.n_free * self.d
        ends = np.concatenate([self.var_i[:, None], self.var_j[:, None]], axis=1)   # (k, 2)
        rows = np.where(ends[:, :, None] >= 0, ends[:, :, None] * d + np.arange(d), N)
        return rows.reshape(-1, 2 * d)


def free_index(n: int, fixed: np.ndarray) -> np.ndarray:
    """Variable index of each vertex (-1 for fixed vertices)."""
    idx = np.full(n, -1, np.int64)
    free = np.ones(n, bool)
    free[fixed] = False
    idx[free] = np.arange(int(free.sum()))
    return idx


def build_pattern(var: np.ndarray, edge_i, edge_j, edges: np.ndarray, d: int) -> Pattern:
    """Pattern of H for the edges ``edges`` (indices into edge_i/edge_j).

    When every free vertex is touched by one of ``edges`` (the usual case), H is made of
    dense d x d blocks and the pattern is derived from its block pattern, which has d*d
    times fewer entries to sort (:func:`_block_pattern`); otherwise an isolated vertex has
    only its diagonal and the entries are sorted one by one (:func:`_scalar_pattern`).
    Both give the same arrays where both apply."""
    n_free = int(var.max()) + 1 if var.size and var.max() >= 0 else 0
    vi, vj = var[edge_i[edges]], var[edge_j[edges]]
    # block (a, b) pairs: ii, ij, ji, jj; drop those touching fixed vertices
    A = np.stack([vi, vi, vj, vj], axis=1)        # (k, 4) block row
    B = np.stack([vi, vj, vi, vj], axis=1)        # (k, 4) block column
    ok = (A >= 0) & (B >= 0)
    touched = np.zeros(n_free, bool)
    touched[A[ok]] = True
    build = _block_pattern if touched.all() else _scalar_pattern
    indptr, indices, slots, diag_slots = build(A, B, ok, n_free, d)
    return Pattern(n_free, d, indptr.astype(np.int32), indices, slots, edges, vi, vj,
                   diag_slots)


def _block_pattern(A, B, ok, n_free: int, d: int):
    """``(indptr, indices, slots, diag_slots)`` from the unique blocks (block column, then
    block row: CSC order), every free vertex's diagonal block among them.  Within block
    column ``c`` (``m_c`` blocks), scalar column ``c*d + cc`` starts at
    ``d*d*ptr_c + cc*d*m_c`` and holds its blocks' ``d`` rows each, in block order."""
    nb = n_free
    diag = np.arange(nb, dtype=np.int64)
    key = np.concatenate([B[ok].astype(np.int64) * nb + A[ok], diag * nb + diag])
    uniq, inv = np.unique(key, return_inverse=True)
    bcol, brow = uniq // nb, uniq % nb
    per_col = np.bincount(bcol, minlength=nb)
    bptr = np.zeros(nb + 1, np.int64)
    bptr[1:] = np.cumsum(per_col)
    in_col = np.arange(uniq.size) - bptr[bcol]
    cc = np.arange(d)
    # pos[b, cc, rr]: where entry (rr, cc) of unique block b sits in H.data
    start = (d * d * bptr[bcol] + d * in_col)[:, None, None] \
        + (d * per_col[bcol])[:, None, None] * cc[None, :, None] + cc[None, None, :]
    indices = np.empty(uniq.size * d * d, np.int32)
    indices[start.ravel()] = np.broadcast_to((brow * d)[:, None, None] + cc[None, None, :],
                                             start.shape).ravel()
    indptr = np.zeros(nb * d + 1, np.int64)
    indptr[1:] = np.cumsum(np.repeat(per_col * d, d))
    nnz = int(indices.size)
    slots = np.full(A.shape + (d, d), nnz, np.int64)
    nok = int(ok.sum())
    slots[ok] = np.swapaxes(start[inv[:nok]], 1, 2)        # (rr, cc) order of a block
    diag_slots = start[inv[nok:]][:, cc, cc].ravel()
    return indptr, indices, slots, diag_slots


def _scalar_pattern(A, B, ok, n_free: int, d: int):
    """``(indptr, indices, slots, diag_slots)`` from every scalar entry, sorted: blocks
    of ``ok`` pairs and the diagonal of every free variable (LM damping needs it, even on a
    vertex no edge touches)."""
    # every block contributes d*d entries at (A*d + r, B*d + c)
    rr, cc = np.meshgrid(np.arange(d), np.arange(d), indexing="ij")
    rows = A[:, :, None, None] * d + rr            # (k, 4, d, d)
    cols = B[:, :, None, None] * d + cc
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
    return indptr, indices, slots, diag_slots

"""Sparse symmetric-positive-definite solver for the NumPy Gauss-Newton / LM engine and the
chordal initialization (:mod:`rbench.init.chordal`); it imports nothing of rbench but its errors.

Every iteration the engine solves the normal equations ``H dx = b`` with ``H = J^T W J``
(+ LM damping).  While the active edge set is fixed the sparsity pattern of ``H`` is fixed,
so the symbolic analysis (fill-reducing ordering, elimination tree, supernodes) is done once
and only the numeric factorization is repeated; a new pattern (edges dropped at weight 0)
triggers a new analysis automatically.

Back-ends
---------
``"cholmod"``
    CHOLMOD through ``scikit-sparse`` 0.4.16 built against Debian's ``libsuitesparse-dev``
    (``make setup`` installs both).  ``analyze`` once, ``Factor.cholesky_inplace`` per
    iteration.  Default ``mode="auto"`` is CHOLMOD's own rule (supernodal when
    flops / nnz(L) >= 40, else simplicial), which on the measured pose graphs picks the
    faster of the two (simplicial for M3500-like 2D systems, supernodal for
    sphere2500-like 3D ones).  Default ``ordering="default"`` is CHOLMOD's (AMD, plus METIS when AMD's fill is
    high, keeping the better).
``"scipy"``
    Pure SciPy (SuperLU ``splu`` in symmetric mode, no pivoting, minimum-degree on
    ``A + A^T``).  The first call on a pattern computes the ordering; later calls with the
    same pattern factor the pre-permuted matrix with the ``NATURAL`` ordering, which skips
    the ordering step (same fill, faster).

The measured choice between these (orderings, simplicial vs supernodal, SciPy) is in
BENCHMARKS.md "Linear solvers of the NumPy engine".
"""
from __future__ import annotations

import time
from typing import Any

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from rbench.errors import ConfigError, RbenchError

__all__ = ["BACKENDS", "NotPositiveDefinite", "SPDSolver", "available_backends", "pcg",
           "CHOLMOD_INSTALL_HINT"]

BACKENDS = ("cholmod", "scipy")

CHOLMOD_INSTALL_HINT = (
    "install SuiteSparse and the binding: `apt-get install libsuitesparse-dev "
    "libopenblas0-pthread` (Debian/Ubuntu; needs a C compiler) then "
    "`pip install scikit-sparse==0.4.16` -- or run `make setup`, which does both; "
    "scikit-sparse 0.5.x needs SuiteSparse 7 and does not build against Debian bookworm's 5.12")

_CHOLMOD_MODES = ("auto", "simplicial", "supernodal")
_CHOLMOD_ORDERINGS = ("default", "amd", "metis", "nesdis", "colamd", "natural", "best")
_SCIPY_ORDERINGS = {"default": "MMD_AT_PLUS_A", "mmd_at_plus_a": "MMD_AT_PLUS_A",
                    "mmd_ata": "MMD_ATA", "colamd": "COLAMD", "natural": "NATURAL"}


class NotPositiveDefinite(RbenchError):
    """The matrix handed to :meth:`SPDSolver.solve` is not (numerically) positive definite.

    Attributes
    ----------
    column : int or None
        Column of ``H`` (original numbering) at which the factorization broke down, when
        the back-end tells.
    backend : str or None
    """

    def __init__(self, message: str, column: int | None = None, backend: str | None = None):
        self.message = message
        self.column = column
        self.backend = backend
        super().__init__(message)

    def __str__(self) -> str:
        where = f" (column {self.column})" if self.column is not None else ""
        return f"{self.message}{where}"

    def __reduce__(self):
        return (type(self), (self.message, self.column, self.backend))


_cholmod_cache: list[Any] = []


def _cholmod():
    """The ``sksparse.cholmod`` module, or None when it cannot be imported."""
    if not _cholmod_cache:
        try:
            from sksparse import cholmod  # type: ignore[import-not-found]
        except (ImportError, OSError):   # OSError: libcholmod.so missing at load time
            cholmod = None
        _cholmod_cache.append(cholmod)
    return _cholmod_cache[0]


def available_backends() -> list[str]:
    """The back-ends usable on this machine, preferred first."""
    return [b for b in BACKENDS if b != "cholmod" or _cholmod() is not None]


def _new_stats() -> dict[str, float | int]:
    return {"analyze_calls": 0, "analyze_seconds": 0.0,
            "factor_calls": 0, "factor_seconds": 0.0,
            "solve_calls": 0, "solve_seconds": 0.0}


class SPDSolver:
    """Solve ``H x = b`` for sparse SPD ``H``, reusing the symbolic analysis across calls.

    Parameters
    ----------
    backend : {"auto", "cholmod", "scipy"}
        ``"auto"`` takes CHOLMOD when ``sksparse`` imports, else SciPy.  An explicit
        back-end that is unknown or not installed is a :class:`~rbench.errors.ConfigError`.
    mode : {"auto", "simplicial", "supernodal"}
        CHOLMOD factorization kind (ignored by SciPy).  ``"auto"`` lets CHOLMOD choose from
        the symbolic analysis (flops per nonzero of L), which is the measured best on 2D and
        3D pose graphs.
    ordering : str
        Fill-reducing ordering.  CHOLMOD: ``"default"``, ``"amd"``, ``"metis"``,
        ``"nesdis"``, ``"colamd"``, ``"natural"``, ``"best"``.  SciPy: ``"default"``
        (= ``"mmd_at_plus_a"``), ``"mmd_ata"``, ``"colamd"``, ``"natural"``.

    Attributes
    ----------
    backend : str
        The back-end in use.
    stats : dict
        ``analyze_calls``, ``factor_calls``, ``solve_calls`` and the cumulative wall seconds
        ``analyze_seconds``, ``factor_seconds``, ``solve_seconds``.  For SciPy the analysis
        of a new pattern is a full ``splu`` with ordering (counted as one analyze *and* one
        factor, its time under ``analyze_seconds``).
    """

    def __init__(self, backend: str = "auto", *, mode: str = "auto", ordering: str = "default"):
        if not isinstance(backend, str):
            raise ConfigError(f"linear-solver backend must be a string, not {backend!r}")
        b = backend.lower()
        if b == "auto":
            b = "cholmod" if _cholmod() is not None else "scipy"
        elif b not in BACKENDS:
            raise ConfigError(f"unknown linear-solver backend {backend!r}; choose one of "
                              f"{', '.join(('auto',) + BACKENDS)}")
        elif b == "cholmod" and _cholmod() is None:
            raise ConfigError("linear-solver backend 'cholmod' is not available "
                              f"(cannot import sksparse.cholmod): {CHOLMOD_INSTALL_HINT}")
        self.backend: str = b
        if mode not in _CHOLMOD_MODES:
            raise ConfigError(f"unknown CHOLMOD mode {mode!r}; choose one of {', '.join(_CHOLMOD_MODES)}")
        self.mode = mode
        ordering = ordering.lower()
        known = _CHOLMOD_ORDERINGS if b == "cholmod" else tuple(_SCIPY_ORDERINGS)
        if ordering not in known:
            raise ConfigError(f"unknown ordering {ordering!r} for backend {b!r}; "
                              f"choose one of {', '.join(known)}")
        self.ordering = ordering
        self.stats: dict[str, float | int] = _new_stats()
        self._indptr: np.ndarray | None = None     # pattern of the last analysis
        self._indices: np.ndarray | None = None
        self._factor: Any = None                   # cholmod Factor
        self._perm: np.ndarray | None = None       # cholmod: P (factor k <- H column perm[k])
        self._is_super = False
        # scipy: q such that H[q][:, q] is factored with NATURAL; gather map for its data
        self._q: np.ndarray | None = None
        self._gather: np.ndarray | None = None
        self._p_indptr: np.ndarray | None = None
        self._p_indices: np.ndarray | None = None
        self._lu: Any = None
        self._lu_permuted = False

    def __repr__(self) -> str:
        return f"SPDSolver(backend={self.backend!r}, mode={self.mode!r}, ordering={self.ordering!r})"

    # ------------------------------------------------------------------ public API
    def solve(self, H: sp.csc_matrix, b: np.ndarray) -> np.ndarray:
        """Solve ``H x = b``.  ``H``: full symmetric (both triangles) CSC, float64, sorted
        indices (other sparse inputs are converted, at a cost).  ``b``: shape (n,) or (n, k).

        Raises :class:`NotPositiveDefinite` when the factorization breaks down.
        """
        H = self._check_matrix(H)
        rhs = np.asarray(b, dtype=np.float64)
        if rhs.ndim not in (1, 2) or rhs.shape[0] != H.shape[0]:
            raise ValueError(f"right-hand side of shape {rhs.shape} for a matrix of shape {H.shape}")
        self._factorize(H)
        t = time.perf_counter()
        x = self._solve_factored(rhs)
        self.stats["solve_calls"] += 1
        self.stats["solve_seconds"] += time.perf_counter() - t
        return x

    def solve_again(self, b: np.ndarray) -> np.ndarray:
        """Solve with the factor of the last :meth:`solve`'s matrix (no factorization)."""
        if self._factor is None and self._lu is None:
            raise ValueError("solve_again before any solve")
        t = time.perf_counter()
        x = self._solve_factored(np.asarray(b, dtype=np.float64))
        self.stats["solve_calls"] += 1
        self.stats["solve_seconds"] += time.perf_counter() - t
        return x

    def factor_only(self, H: sp.csc_matrix) -> float:
        """Seconds for one numeric factorization of ``H`` (the benchmark's floor).

        A new pattern is analysed first, outside the timed part (for SciPy the timed part is
        an ``splu`` with the ordering already applied).  Raises :class:`NotPositiveDefinite`
        like :meth:`solve`.
        """
        H = self._check_matrix(H)
        if not self._same_pattern(H):
            self._factorize(H)      # analysis (+ a first factorization), not timed
        return self._numeric(H)

    def reset(self) -> None:
        """Forget the symbolic analysis (the next call analyses again); keeps stats."""
        self._indptr = self._indices = None
        self._factor = self._perm = self._q = self._gather = self._lu = None
        self._p_indptr = self._p_indices = None

    # ------------------------------------------------------------------ internals
    @staticmethod
    def _check_matrix(H) -> sp.csc_matrix:
        if not sp.issparse(H):
            raise TypeError(f"H must be a scipy.sparse matrix, not {type(H).__name__}")
        if H.shape[0] != H.shape[1]:
            raise ValueError(f"H must be square, got shape {H.shape}")
        if H.format != "csc":
            H = H.tocsc()
        if H.dtype != np.float64:
            H = H.astype(np.float64)
        if not H.has_sorted_indices:
            H = H.sorted_indices()
        return H

    def _same_pattern(self, H: sp.csc_matrix) -> bool:
        return (self._indptr is not None
                and self._indptr.shape == H.indptr.shape
                and self._indices.shape == H.indices.shape
                and np.array_equal(self._indptr, H.indptr)
                and np.array_equal(self._indices, H.indices))

    def _remember_pattern(self, H: sp.csc_matrix) -> None:
        self._indptr = H.indptr.copy()
        self._indices = H.indices.copy()

    def _factorize(self, H: sp.csc_matrix) -> None:
        if self._same_pattern(H):
            self._numeric(H)
            return
        self.reset()
        if self.backend == "cholmod":
            self._analyze_cholmod(H)
            self._numeric(H)
        else:
            self._analyze_scipy(H)    # includes the first factorization

    # ---- CHOLMOD
    def _analyze_cholmod(self, H: sp.csc_matrix) -> None:
        cholmod = _cholmod()
        t = time.perf_counter()
        try:
            F = cholmod.analyze(H, mode=self.mode, ordering_method=self.ordering)
        except cholmod.CholmodTooLargeError:
            # 32-bit CHOLMOD cannot hold the factor: redo with 64-bit indices
            F = cholmod.analyze(H, mode=self.mode, ordering_method=self.ordering, use_long=True)
        self._perm = F.P()
        self._factor = F
        self.stats["analyze_calls"] += 1
        self.stats["analyze_seconds"] += time.perf_counter() - t
        self._remember_pattern(H)

    def _numeric(self, H: sp.csc_matrix) -> float:
        if self.backend == "cholmod":
            return self._numeric_cholmod(H)
        return self._numeric_scipy(H)

    def _numeric_cholmod(self, H: sp.csc_matrix) -> float:
        cholmod = _cholmod()
        F = self._factor
        t = time.perf_counter()
        try:
            F.cholesky_inplace(H)
        except cholmod.CholmodNotPositiveDefiniteError as e:
            self._count_factor(t)
            col = getattr(e, "column", None)
            raise NotPositiveDefinite("CHOLMOD: matrix is not positive definite",
                                      self._original_column(col), "cholmod") from e
        dt = self._count_factor(t)
        # A simplicial factorization is LDL', which CHOLMOD completes on indefinite
        # matrices (it stops only on an exact zero pivot): check the signs of D.
        # (sksparse does not expose is_super, so under mode="auto" D is checked too: for a
        # supernodal LL' factor D = diag(L)^2 > 0 always; ~1 ms on sphere2500 vs 70 ms.)
        if self.mode != "supernodal":
            d = F.D()
            bad = np.flatnonzero(~(d > 0))
            if bad.size:
                raise NotPositiveDefinite("CHOLMOD: matrix is not positive definite "
                                          f"(LDL' pivot {d[bad[0]]:.3g})",
                                          self._original_column(int(bad[0])), "cholmod")
        return dt

    def _original_column(self, k) -> int | None:
        if k is None or self._perm is None or not (0 <= int(k) < self._perm.size):
            return None
        return int(self._perm[int(k)])

    # ---- SciPy
    def _splu(self, A: sp.csc_matrix, permc: str):
        try:
            return spla.splu(A, permc_spec=permc, diag_pivot_thresh=0.0,
                             options=dict(SymmetricMode=True))
        except RuntimeError as e:      # "Factor is exactly singular"
            raise NotPositiveDefinite(f"SuperLU: {e}", None, "scipy") from e

    def _check_lu(self, lu, cols: np.ndarray | None) -> None:
        """Positive definite <=> no row pivoting happened and every pivot is > 0."""
        d = lu.U.diagonal()
        bad = np.flatnonzero(~(d > 0))
        pivoted = not np.array_equal(lu.perm_r, lu.perm_c)
        if bad.size or pivoted:
            col = None
            if bad.size:
                k = int(bad[0])                          # U column k = A column inv(perm_c)[k]
                j = int(np.flatnonzero(lu.perm_c == k)[0])
                col = int(cols[j]) if cols is not None else j
            why = f"pivot {d[bad[0]]:.3g}" if bad.size else "a zero pivot forced row pivoting"
            raise NotPositiveDefinite(f"SuperLU: matrix is not positive definite ({why})",
                                      col, "scipy")

    def _analyze_scipy(self, H: sp.csc_matrix) -> None:
        permc = _SCIPY_ORDERINGS[self.ordering]
        t = time.perf_counter()
        self.stats["analyze_calls"] += 1
        self.stats["factor_calls"] += 1
        try:
            lu = self._splu(H, permc)
        finally:
            self.stats["analyze_seconds"] += time.perf_counter() - t
        # Reuse the ordering: q[k] = column of H that comes k-th.  H[q][:, q] has the pattern
        # (indptr, indices) kept below and data H.data[gather].
        n = H.shape[0]
        q = np.argsort(lu.perm_c)
        probe = sp.csc_matrix((np.arange(H.nnz, dtype=np.float64), H.indices, H.indptr),
                              shape=H.shape)
        Pp = probe[q][:, q].tocsc()
        Pp.sort_indices()
        self._q = q
        self._gather = Pp.data.astype(np.int64)
        self._p_indptr, self._p_indices = Pp.indptr, Pp.indices
        self._lu, self._lu_permuted = lu, False
        self._remember_pattern(H)
        assert self._gather.size == H.nnz and n == q.size
        try:       # after keeping the ordering: an LM retry with more damping re-uses it
            self._check_lu(lu, None)
        except NotPositiveDefinite:
            self._lu = None
            raise

    def _numeric_scipy(self, H: sp.csc_matrix) -> float:
        t = time.perf_counter()
        Hp = sp.csc_matrix((H.data[self._gather], self._p_indices, self._p_indptr),
                           shape=H.shape)
        try:
            lu = self._splu(Hp, "NATURAL")
            self._check_lu(lu, self._q)
        except NotPositiveDefinite:
            self._count_factor(t)
            self._lu = None
            raise
        self._lu, self._lu_permuted = lu, True
        return self._count_factor(t)

    # ---- shared
    def _count_factor(self, t0: float) -> float:
        dt = time.perf_counter() - t0
        self.stats["factor_calls"] += 1
        self.stats["factor_seconds"] += dt
        return dt

    def _solve_factored(self, rhs: np.ndarray) -> np.ndarray:
        if self.backend == "cholmod":
            return np.asarray(self._factor(rhs), dtype=np.float64)
        if not self._lu_permuted:
            return self._lu.solve(rhs)
        q = self._q
        y = self._lu.solve(np.ascontiguousarray(rhs[q]))
        x = np.empty_like(y)
        x[q] = y
        return x


def pcg(H: sp.spmatrix, b: np.ndarray, precondition: SPDSolver, P: sp.csc_matrix,
        rtol: float = 1e-10, maxiter: int = 100) -> np.ndarray | None:
    """``H x = b`` by conjugate gradients preconditioned with ``P`` (factored once by
    ``precondition``), every column of ``b (n, r)`` at once; ``None`` when some column's
    residual is not below ``rtol`` of its right-hand side within ``maxiter`` iterations
    (the caller then factors ``H`` itself).

    Why: a system filled in by many random long loop closures (an outlier-ridden pose
    graph) has a nearly dense Cholesky factor, yet is well conditioned against a sparse
    ``P`` that keeps the graph's odometry whole and only the diagonal blocks of the loop
    closures (:class:`rbench.init.chordal.LinearLSQ`): a few dozen matrix products then
    replace a factorization that costs seconds.  Deterministic: a fixed iteration rule."""
    if maxiter < 1:
        return None
    b = np.asarray(b, float).reshape(H.shape[0], -1)
    x = np.zeros_like(b)
    r = b.copy()
    bound = rtol * np.linalg.norm(b, axis=0)
    if np.all(np.linalg.norm(r, axis=0) <= bound):
        return x
    z = precondition.solve(P, r)
    p = z.copy()
    rz = np.einsum("ij,ij->j", r, z)
    for _ in range(maxiter):
        Hp = H @ p
        alpha = rz / np.einsum("ij,ij->j", p, Hp)
        x += alpha * p
        r -= alpha * Hp
        if np.all(np.linalg.norm(r, axis=0) <= bound):
            return x
        z = precondition.solve_again(r)
        rz, rz_old = np.einsum("ij,ij->j", r, z), rz
        p = z + (rz / rz_old) * p
    return None

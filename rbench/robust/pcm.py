"""PCM, Pairwise Consistency Maximization (Mangelson, Dominic, Eustice, Vasudevan, ICRA 2018),
as a loop-closure pre-filter in front of any method (``pcm+gnc-tls``, ``pcm+l2``, ...).

Three steps, as in Kimera-RPGO's ``Pcm`` (``KimeraRPGO/outlier/Pcm.h``):

1. **Odometry check**: a loop closure ``i -> j`` (measurement ``Z``, covariance ``S_z``) is
   compared with dead-reckoned odometry: ``E = Z^-1 T_ij``, ``T_ij = X_i^-1 X_j`` from the
   odometry chain, ``chi2 = Log(E)^T S_E^-1 Log(E)`` with ``S_E = S_T + Ad(E^-1) S_z
   Ad(E^-1)^T``; rejected when ``chi2 > chi2.ppf(odom_prob, d)``.
2. **Pairwise consistency** of two surviving loop closures ``a = (i_a -> j_a)`` and
   ``b = (i_b -> j_b)`` (Mangelson et al., eq. 4): the cycle

       E_ab = Z_a * T(j_a, j_b) * Z_b^-1 * T(i_b, i_a)

   is the identity for two correct measurements; they are consistent when
   ``Log(E_ab)^T S_ab^-1 Log(E_ab) <= chi2.ppf(prob, d)``.  ``S_ab`` is the first-order
   covariance of the right perturbation of ``E_ab``: with suffix products
   ``S1 = T(j_a, j_b) Z_b^-1 T(i_b, i_a)``, ``S3 = Z_b^-1 T(i_b, i_a)``,
   ``S2 = X_jb S3`` (dead-reckoned ``X``), ``A1 = Ad(S1^-1)``, ``A3 = -Ad(S3^-1)``,
   ``A2 = Ad(S2^-1)``, ``A4 = Ad(X_ia^-1)``:

       S_ab = A1 S_a A1^T + A3 S_b A3^T + sum_m K_m G_m K_m^T,   K_m = c2_m A2 + c4_m A4,

   where ``G_m = Ad(X_m+1) S_m Ad(X_m+1)^T`` is odometry edge m's covariance in the chain's
   first frame and ``c2_m, c4_m`` in {-1, 0, 1} say whether (and in which direction) the
   paths ``j_a -> j_b`` and ``i_b -> i_a`` cross edge m.  An odometry edge both paths
   cross counts once with both coefficients (the paths' errors are correlated, not
   independent as in Kimera-RPGO, which composes the two paths separately).  ``K_m`` is
   constant between the four endpoints, so the sum is three differences of the cumulative
   ``C_k = sum_{m<k} G_m``: O(1) per pair, vectorized over chunks of pairs.
3. **Maximum clique** of the consistency graph: the accepted loop closures
   (:func:`max_clique`: exact by networkx on the k-core-pruned graph, or a PMC-style greedy
   heuristic, or ``auto``).

Thresholds are chi-square probabilities for the edge dimension d (3 in 2D, 6 in 3D), as
rbench's other thresholds: ``k = sqrt(chi2.ppf(p, d))`` sigma.  The odometry chain is the
graph's odometry edges between consecutive poses (either direction; the first of parallel
edges); a missing one is an error naming the gap.
"""
from __future__ import annotations

import dataclasses
import time

import numpy as np

from rbench.numerics import lie
from rbench.errors import ConfigError
from rbench.graph.spanning_tree import chain_odometry
from rbench.graph.model import EdgeKind, PoseGraph

CLIQUE_MODES = ("auto", "exact", "heuristic")
DEFAULT_ODOM_PROB = 1 - 1e-6
DEFAULT_PAIR_PROB = 1 - 1e-6
AUTO_EXACT_MAX = 100
"""``auto`` runs the exact solver when the heuristic's clique is not proven maximum and
at most this many vertices could belong to a larger one: networkx's branch and bound is
exponential, and PCM's graphs are nearly complete (BENCHMARKS.md "PCM": about 1 s for
~100 candidates, tens of seconds for ~300)."""
CHUNK_ELEMENTS = 2 ** 21
"""Pairs per chunk times d^2: bounds the pairwise step's temporaries (~16 MB each)."""


@dataclasses.dataclass(frozen=True)
class PcmParams:
    """``odom_prob``, ``prob``: chi-square probabilities of the odometry check and of
    the pairwise test (sigma threshold ``sqrt(chi2.ppf(p, d))``); ``clique``: one of
    :data:`CLIQUE_MODES`."""

    odom_prob: float = DEFAULT_ODOM_PROB
    prob: float = DEFAULT_PAIR_PROB
    clique: str = "auto"

    def __post_init__(self):
        for name in ("odom_prob", "prob"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 < v < 1.0:
                raise ConfigError(f"pcm_{name} must be a probability in (0, 1), got {v!r}")
        if self.clique not in CLIQUE_MODES:
            raise ConfigError(f"pcm_clique must be one of {', '.join(CLIQUE_MODES)}, "
                              f"got {self.clique!r}")

    def thresholds(self, dof: int) -> tuple[float, float]:
        """The chi-square thresholds (squared sigma units) of the two tests."""
        from rbench.numerics import chi2

        return float(chi2.ppf(self.odom_prob, dof)), float(chi2.ppf(self.prob, dof))


@dataclasses.dataclass(frozen=True)
class PcmResult:
    """``keep``: per graph edge, False for rejected loop closures (True for every other
    edge); ``loops``: the graph's loop-closure edge indices; ``odom_chi2`` per loop
    closure; ``accepted``: the edge indices of the maximum clique."""

    keep: np.ndarray
    loops: np.ndarray
    odom_chi2: np.ndarray
    accepted: np.ndarray
    odom_rejected: int
    consistent_pairs: int
    clique_method: str
    clique_proven: bool
    odom_time_s: float
    pairwise_time_s: float
    clique_time_s: float

    @property
    def rejected(self) -> int:
        return int(self.loops.size - self.accepted.size)

    @property
    def time_s(self) -> float:
        return self.odom_time_s + self.pairwise_time_s + self.clique_time_s

    def summary(self) -> dict[str, float | int | str | bool]:
        """Scalars for a run record's ``extra`` (``pcm_`` prefixed)."""
        return {"pcm_loop_closures": int(self.loops.size), "pcm_odom_rejected": self.odom_rejected,
                "pcm_consistent_pairs": self.consistent_pairs,
                "pcm_clique_size": int(self.accepted.size), "pcm_clique": self.clique_method,
                "pcm_clique_proven": self.clique_proven, "pcm_odom_time_s": self.odom_time_s,
                "pcm_pairwise_time_s": self.pairwise_time_s,
                "pcm_clique_time_s": self.clique_time_s}


# ------------------------------------------------------------------------------ odometry
@dataclasses.dataclass(frozen=True)
class Chain:
    """Dead-reckoned poses ``X`` (the first pose is the identity) and the cumulative
    covariance ``C[k] = sum_{m<k} G_m`` in the first pose's frame (module doc)."""

    dim: int
    X: np.ndarray
    C: np.ndarray

    def path(self, i: np.ndarray, j: np.ndarray) -> np.ndarray:
        """Covariance ``|C_j - C_i|`` of the odometry between poses i and j, first frame."""
        return self.C[np.maximum(i, j)] - self.C[np.minimum(i, j)]


def odometry_chain(graph: PoseGraph) -> Chain:
    """The graph's odometry chain (module doc).  Raises ConfigError when a consecutive
    pair of poses has no odometry edge."""
    dim, n = graph.dim, graph.n_poses
    od = np.flatnonzero((graph.kind == EdgeKind.ODOMETRY)
                        & (np.abs(graph.edge_i - graph.edge_j) == 1))
    lo = np.minimum(graph.edge_i[od], graph.edge_j[od])
    first = np.full(max(n - 1, 0), -1, np.int64)
    first[lo[::-1]] = od[::-1]                       # the first edge of each step
    gaps = np.flatnonzero(first < 0)
    if gaps.size:
        ids = graph.ids
        where = ", ".join(f"{ids[k]}-{ids[k + 1]}" for k in gaps[:5])
        more = f" and {gaps.size - 5} more" if gaps.size > 5 else ""
        raise ConfigError(f"pcm: the odometry chain of {graph.name or 'the graph'} is broken "
                          f"(no odometry edge between poses {where}{more}); PCM needs one "
                          "chain of odometry edges through every pose")
    Z = graph.measurements[first].copy()
    S = np.linalg.inv(graph.information[first])
    back = graph.edge_i[first] > graph.edge_j[first]
    if np.any(back):                     # (Z Exp(e))^-1 = Z^-1 Exp(-Ad(Z) e)
        S[back] = _sandwich(lie.adjoint(dim, Z[back]), S[back])
        Z[back] = lie.inverse(dim, Z[back])
    X = chain_odometry(dim, lie.identity(dim), Z)
    C = np.zeros((n,) + S.shape[1:])
    np.cumsum(_sandwich(lie.adjoint(dim, X[1:]), S), axis=0, out=C[1:])
    return Chain(dim, X, C)


def _sandwich(A, S):
    return A @ S @ np.swapaxes(A, -1, -2)


def _pack(M: np.ndarray) -> np.ndarray:
    """Upper triangles ``(q, ...)`` (q = d(d+1)/2, entry first) of symmetric ``(..., d, d)``."""
    k, l = np.triu_indices(M.shape[-1])
    return np.moveaxis(M[..., k, l], -1, 0)


def _sandwich_basis(A: np.ndarray) -> np.ndarray:
    """``Q (q, q, n)`` with ``pack(A X A^T) = Q^T pack(X)`` for every symmetric X:
    ``Q[kl, mn] = A[m,k] A[n,l] + [k != l] A[m,l] A[n,k]``."""
    k, l = np.triu_indices(A.shape[-1])
    m, n = k[None, :], l[None, :]
    k, l = k[:, None], l[:, None]
    Q = A[:, m, k] * A[:, n, l] + (k != l) * A[:, m, l] * A[:, n, k]
    return np.ascontiguousarray(np.moveaxis(Q, 0, -1))


@dataclasses.dataclass(frozen=True)
class Loops:
    """Loop closures ``i -> j`` in the chain's first frame: ``D = X_i Z X_j^-1`` (the
    identity when Z agrees with odometry), ``Dinv``, ``ad = Ad(D)``, and packed upper
    triangles (entry first, :func:`_pack`) of ``W = Ad(X_j) S_z Ad(X_j)^T``,
    ``U = Ad(D) W Ad(D)^T``, ``Ci = C[i]``, ``Cj = C[j]``, ``H = Ad(D) C[j] Ad(D)^T``;
    ``Q``: :func:`_sandwich_basis` of ``Ad(D)``."""

    i: np.ndarray
    j: np.ndarray
    D: np.ndarray
    Dinv: np.ndarray
    ad: np.ndarray
    W: np.ndarray
    U: np.ndarray
    Ci: np.ndarray
    Cj: np.ndarray
    H: np.ndarray
    Q: np.ndarray

    @classmethod
    def make(cls, chain: Chain, i, j, Z, S_z) -> "Loops":
        dim = chain.dim
        D = lie.compose(dim, lie.compose(dim, chain.X[i], Z), lie.inverse(dim, chain.X[j]))
        ad = lie.adjoint(dim, D)
        W = _sandwich(lie.adjoint(dim, chain.X[j]), S_z)
        return cls(i, j, D, lie.inverse(dim, D), ad, _pack(W), _pack(_sandwich(ad, W)),
                   _pack(chain.C[i]), _pack(chain.C[j]), _pack(_sandwich(ad, chain.C[j])),
                   _sandwich_basis(ad))

    def take(self, k: np.ndarray) -> "Loops":
        """The loop closures ``k`` (per-loop arrays: first axis; packed ones: last)."""
        first = ("i", "j", "D", "Dinv", "ad")
        return Loops(*(getattr(self, f.name)[k] if f.name in first else getattr(self, f.name)[..., k]
                       for f in dataclasses.fields(self)))


def mahalanobis_sq(S: np.ndarray, r: np.ndarray) -> np.ndarray:
    """``r^T S^-1 r`` for packed SPD matrices ``S (q, ...)`` (:func:`_pack`) and vectors
    ``r (d, ...)``: a Cholesky factorization unrolled over the d <= 6 columns, each entry
    an array over the pairs (LAPACK's batched solve loops per matrix).  Not positive
    definite: inf."""
    d = r.shape[0]
    at = np.zeros((d, d), np.int64)
    at[np.triu_indices(d)] = np.arange(S.shape[0])
    at = np.maximum(at, at.T)
    L: dict[tuple[int, int], np.ndarray] = {}
    ok = np.ones(r.shape[1:], bool)
    y = []
    for k in range(d):
        piv = S[at[k, k]] - sum(L[k, t] ** 2 for t in range(k))
        ok &= piv > 0
        L[k, k] = np.sqrt(np.where(ok, piv, 1.0))
        for m in range(k + 1, d):
            L[m, k] = (S[at[m, k]] - sum(L[m, t] * L[k, t] for t in range(k))) / L[k, k]
        y.append((r[k] - sum(L[k, t] * y[t] for t in range(k))) / L[k, k])
    return np.where(ok, sum(v * v for v in y), np.inf)


def odometry_chi2(chain: Chain, loops: Loops) -> np.ndarray:
    """Step 1's ``chi2``, computed in the first frame: conjugating ``E = Z^-1 T_ij`` by
    the (fixed) ``X_j`` gives ``D^-1``, whose perturbation has covariance
    ``|C_j - C_i| + U``; the chi-square value is unchanged."""
    S = _pack(chain.path(loops.i, loops.j)) + loops.U
    return mahalanobis_sq(S, lie.log(chain.dim, loops.D).T)


# ------------------------------------------------------------------------------ pairwise
def pair_chi2(chain: Chain, loops: Loops, rows, cols) -> np.ndarray:
    """Step 2's ``chi2`` of every pair ``(a, b)``, a in ``rows``, b in ``cols`` (index
    arrays or slices of ``loops``), as an ``(R, N)`` array.

    The module doc's formula conjugated by the fixed ``X_ia`` (which leaves the
    chi-square value unchanged): ``X_ia E_ab X_ia^-1 = D_a D_b^-1``, ``A4 -> I``,
    ``A2 -> Ad(D_b)``, ``A1 -> Ad(D_b) Ad(X_ja)``, ``A3 -> -Ad(D_b) Ad(X_jb)``, so

        S = Ad(D_b) (W_a + P2) Ad(D_b)^T + U_b + P4 + Ad(D_b) O + O Ad(D_b)^T

    with ``P2 = |C_jb - C_ja| = s2 (C_jb - C_ja)``, ``P4 = s4 (C_ia - C_ib)`` (the two
    odometry paths, s2, s4 their directions) and ``O = s2 s4 (C[hi] - C[lo])`` over
    ``[lo, hi)``, the odometry edges both paths cross.  The first term is one matrix
    product for all pairs: ``pack(Ad_b X Ad_b^T) = Q_b^T pack(X)``, X = ``W_a`` or
    ``C_ja``."""
    dim, C = chain.dim, chain.C
    ia, ja = loops.i[rows][:, None], loops.j[rows][:, None]
    ib, jb = loops.i[cols][None], loops.j[cols][None]
    q, R, N = loops.W.shape[0], ia.shape[0], ib.shape[1]
    Q = loops.Q[..., cols].reshape(q, -1)
    G = (np.concatenate([loops.W[:, rows], loops.Cj[:, rows]], axis=1).T @ Q).reshape(2, R, q, N)
    s2, s4 = np.sign(jb - ja)[:, None], np.sign(ia - ib)[:, None]
    S = G[0] + s2 * (loops.H[:, cols][None] - G[1]) + loops.U[:, cols][None]
    S += s4 * (loops.Ci[:, rows].T[:, :, None] - loops.Ci[:, cols][None])
    lo = np.maximum(np.minimum(ja, jb), np.minimum(ia, ib))
    hi = np.minimum(np.maximum(ja, jb), np.maximum(ia, ib))
    ra, cb = np.nonzero(hi > lo)
    if ra.size:
        O = (s2 * s4)[ra, 0, cb][:, None, None] * (C[hi[ra, cb]] - C[lo[ra, cb]])
        T = loops.ad[cols][cb] @ O
        S[ra, :, cb] += _pack(T + np.swapaxes(T, -1, -2)).T
    E = lie.compose(dim, loops.D[rows][:, None], loops.Dinv[cols][None])
    return mahalanobis_sq(np.moveaxis(S, 1, 0), np.moveaxis(lie.log(dim, E), -1, 0))


def consistency_graph(chain: Chain, loops: Loops, threshold: float,
                      rows_per_tile: int = 32) -> np.ndarray:
    """Dense boolean adjacency of ``loops``: pairs ``a < b`` whose cycle ``chi2 <=
    threshold``, computed in tiles of ``rows_per_tile`` rows by about
    :data:`CHUNK_ELEMENTS` / (rows * q) columns."""
    n, q = loops.i.shape[0], loops.W.shape[0]
    adj = np.zeros((n, n), bool)
    width = max(rows_per_tile, CHUNK_ELEMENTS // (rows_per_tile * q))
    for r0 in range(0, n, rows_per_tile):
        r1 = min(n, r0 + rows_per_tile)
        for c0 in range(r0 + 1, n, width):
            c1 = min(n, c0 + width)
            ok = pair_chi2(chain, loops, slice(r0, r1), slice(c0, c1)) <= threshold
            ok &= np.arange(r0, r1)[:, None] < np.arange(c0, c1)[None]
            adj[r0:r1, c0:c1] |= ok
    return adj | adj.T


# ------------------------------------------------------------------------------ cliques
def core_numbers(adj: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Core number of every vertex by peeling minimum-degree vertices (O(n) NumPy rounds
    of O(n)), and the set left when the remaining graph first is a clique (every vertex
    adjacent to all others): a clique found on the way."""
    n = adj.shape[0]
    deg = adj.sum(1).astype(np.int64)
    alive = np.ones(n, bool)
    core = np.zeros(n, np.int64)
    big = np.iinfo(np.int64).max
    k, clique = 0, None
    for left in range(n, 0, -1):
        v = int(np.argmin(np.where(alive, deg, big)))
        if clique is None and deg[v] == left - 1:
            clique = np.flatnonzero(alive)
        k = max(k, int(deg[v]))
        core[v] = k
        alive[v] = False
        deg -= adj[v]
    return core, (np.zeros(0, np.int64) if clique is None else clique)


def _greedy(adj: np.ndarray, seed: int, allowed: np.ndarray, key: np.ndarray) -> list[int]:
    """Grow a clique from ``seed``: repeatedly add the allowed common neighbour of highest
    ``key`` (PMC's order: core number, then degree)."""
    clique, cand = [seed], adj[seed] & allowed
    while cand.any():
        u = int(np.argmax(np.where(cand, key, -1)))
        clique.append(u)
        cand &= adj[u]
    return clique


def clique_heuristic(adj: np.ndarray, max_seeds: int = 64,
                     cores=None) -> tuple[np.ndarray, bool]:
    """A large clique and whether it is proven maximum.  In the spirit of PMC's heuristic
    (Rossi et al. 2015): the clique left by core peeling, then greedy growth from up to
    ``max_seeds`` seeds in decreasing core-number order, each restricted to vertices whose
    core number allows a larger clique; proven when fewer than ``|best| + 1`` vertices have
    core number >= ``|best|`` (each member of a larger clique would need one).  ``cores``:
    :func:`core_numbers` of ``adj`` when already computed."""
    n = adj.shape[0]
    if n == 0:
        return np.zeros(0, np.int64), True
    core, best = cores if cores is not None else core_numbers(adj)
    best = list(best) if best.size else [0]
    key = core * (n + 1) + adj.sum(1)
    for v in np.argsort(-key, kind="stable")[:max_seeds]:
        if core[v] < len(best):          # sorted: no later seed can do better
            break
        c = _greedy(adj, int(v), core >= len(best), key)
        if len(c) > len(best):
            best = c
    return np.sort(np.asarray(best, np.int64)), bool(_contenders(core, len(best)).size == 0)


def _contenders(core: np.ndarray, size: int) -> np.ndarray:
    """Vertices that could belong to a clique larger than ``size`` (core number >=
    ``size``), or none when there are too few of them to form one."""
    sub = np.flatnonzero(core >= size)
    return sub if sub.size > size else sub[:0]


def clique_exact(adj: np.ndarray, cores=None) -> np.ndarray:
    """A maximum clique: the heuristic's, unless networkx's ``max_weight_clique`` (branch
    and bound; unit weights) finds a larger one among the vertices whose core number
    allows it (:func:`_contenders`)."""
    import networkx as nx

    cores = cores if cores is not None else core_numbers(adj)
    best, proven = clique_heuristic(adj, cores=cores)
    sub = _contenders(cores[0], best.size)
    if proven or sub.size == 0:
        return best
    u, v = np.nonzero(np.triu(adj[np.ix_(sub, sub)], 1))
    g = nx.Graph()
    g.add_nodes_from(range(sub.size))
    g.add_edges_from(zip(u.tolist(), v.tolist()))
    found, _ = nx.max_weight_clique(g, weight=None)
    return np.sort(sub[found]) if len(found) > best.size else best


def max_clique(adj: np.ndarray, mode: str = "auto") -> tuple[np.ndarray, str, bool]:
    """``(members, method used, proven maximum)`` for ``mode`` in :data:`CLIQUE_MODES`;
    ``auto``: the heuristic, then the exact solver when its clique is not proven and at
    most :data:`AUTO_EXACT_MAX` vertices could form a larger one."""
    cores = core_numbers(adj)
    if mode == "exact":
        return clique_exact(adj, cores), "exact", True
    best, proven = clique_heuristic(adj, cores=cores)
    if mode == "auto" and not proven and _contenders(cores[0], best.size).size <= AUTO_EXACT_MAX:
        return clique_exact(adj, cores), "exact", True
    return best, "heuristic", proven


# ------------------------------------------------------------------------------ PCM
def drop_rejected(graph: PoseGraph, keep: np.ndarray) -> PoseGraph:
    """``graph`` with only the edges ``keep`` (what the adapter behind PCM solves)."""
    return graph.edge_subset(keep)


@dataclasses.dataclass(frozen=True)
class Consistency:
    """Steps 1 and 2: the graph's loop-closure edge indices ``loops``, their odometry
    ``odom_chi2``, the ``candidates`` that pass (indices into ``loops``) and the
    candidates' consistency graph ``adj``, with the two steps' times."""

    loops: np.ndarray
    odom_chi2: np.ndarray
    candidates: np.ndarray
    adj: np.ndarray
    odom_time_s: float
    pairwise_time_s: float


def consistency(graph: PoseGraph, params: PcmParams) -> Consistency:
    """PCM's odometry check and pairwise consistency graph of ``graph`` (module doc)."""
    t0 = time.perf_counter()
    chain = odometry_chain(graph)
    loops = np.flatnonzero(graph.loop_mask)
    lc = Loops.make(chain, graph.edge_i[loops], graph.edge_j[loops],
                    graph.measurements[loops], np.linalg.inv(graph.information[loops]))
    t_odom, t_pair = params.thresholds(graph.tangent_dim)
    chi2 = odometry_chi2(chain, lc)
    cand = np.flatnonzero(chi2 <= t_odom)
    t1 = time.perf_counter()
    adj = consistency_graph(chain, lc.take(cand), t_pair)
    return Consistency(loops, chi2, cand, adj, t1 - t0, time.perf_counter() - t1)


def run(graph: PoseGraph, params: PcmParams | None = None) -> PcmResult:
    """PCM on ``graph`` (module doc): which loop closures to keep."""
    params = params or PcmParams()
    c = consistency(graph, params)
    t0 = time.perf_counter()
    members, method, proven = max_clique(c.adj, params.clique)
    t_clique = time.perf_counter() - t0
    accepted = c.loops[c.candidates[members]]
    keep = ~graph.loop_mask
    keep[accepted] = True
    return PcmResult(keep, c.loops, c.odom_chi2, accepted,
                     int(c.loops.size - c.candidates.size), int(np.count_nonzero(c.adj)) // 2,
                     method, proven, c.odom_time_s, c.pairwise_time_s, t_clique)

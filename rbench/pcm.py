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
   ``Log(E_ab)^T S_ab^-1 Log(E_ab) <= chi2.ppf(pair_prob, d)``.  ``S_ab`` is the first-order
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

from . import lie
from .errors import ConfigError
from .initialization import chain_odometry
from .model import EdgeKind, PoseGraph

CLIQUE_MODES = ("auto", "exact", "heuristic")
DEFAULT_ODOM_PROB = 1 - 1e-6
DEFAULT_PAIR_PROB = 1 - 1e-6
AUTO_EXACT_MAX = 300
"""``auto`` runs the exact solver when the heuristic's clique is not proven maximum and
at most this many vertices could belong to a larger one."""
CHUNK_ELEMENTS = 2 ** 21
"""Pairs per chunk times d^2: bounds the pairwise step's temporaries (~16 MB each)."""


@dataclasses.dataclass(frozen=True)
class PcmParams:
    """``odom_prob``, ``pair_prob``: chi-square probabilities of the odometry check and of
    the pairwise test (sigma threshold ``sqrt(chi2.ppf(p, d))``); ``clique``: one of
    :data:`CLIQUE_MODES`."""

    odom_prob: float = DEFAULT_ODOM_PROB
    pair_prob: float = DEFAULT_PAIR_PROB
    clique: str = "auto"

    def __post_init__(self):
        for name in ("odom_prob", "pair_prob"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 < v < 1.0:
                raise ConfigError(f"pcm {name} must be a probability in (0, 1), got {v!r}")
        if self.clique not in CLIQUE_MODES:
            raise ConfigError(f"pcm clique must be one of {', '.join(CLIQUE_MODES)}, "
                              f"got {self.clique!r}")

    def thresholds(self, dof: int) -> tuple[float, float]:
        """The chi-square thresholds (squared sigma units) of the two tests."""
        from scipy import stats

        return float(stats.chi2.ppf(self.odom_prob, dof)), float(stats.chi2.ppf(self.pair_prob, dof))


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


@dataclasses.dataclass(frozen=True)
class Loops:
    """Loop closures ``i -> j`` in the chain's first frame: ``D = X_i Z X_j^-1`` (the
    identity when Z agrees with odometry), ``ad = Ad(D)``, ``W = Ad(X_j) S_z Ad(X_j)^T``
    and ``U = Ad(D) W Ad(D)^T``."""

    i: np.ndarray
    j: np.ndarray
    D: np.ndarray
    ad: np.ndarray
    W: np.ndarray
    U: np.ndarray

    @classmethod
    def make(cls, chain: Chain, i, j, Z, S_z) -> "Loops":
        dim = chain.dim
        D = lie.compose(dim, lie.compose(dim, chain.X[i], Z), lie.inverse(dim, chain.X[j]))
        ad = lie.adjoint(dim, D)
        W = _sandwich(lie.adjoint(dim, chain.X[j]), S_z)
        return cls(i, j, D, ad, W, _sandwich(ad, W))

    def take(self, k: np.ndarray) -> "Loops":
        return Loops(*(getattr(self, f.name)[k] for f in dataclasses.fields(self)))


def _sandwich(A, S):
    return A @ S @ np.swapaxes(A, -1, -2)


def mahalanobis_sq(S: np.ndarray, r: np.ndarray) -> np.ndarray:
    """``r^T S^-1 r`` for stacks of SPD matrices ``(B, d, d)`` and vectors ``(B, d)``: a
    Cholesky factorization unrolled over the d <= 6 columns and vectorized over B
    (LAPACK's batched solve loops per matrix).  Not positive definite: inf."""
    B, d = r.shape
    L = np.zeros_like(S)
    ok = np.ones(B, bool)
    for k in range(d):
        piv = S[:, k, k] - np.einsum("bj,bj->b", L[:, k, :k], L[:, k, :k])
        ok &= piv > 0
        L[:, k, k] = np.sqrt(np.where(ok, piv, 1.0))
        if k + 1 < d:
            off = S[:, k + 1:, k] - np.einsum("bij,bj->bi", L[:, k + 1:, :k], L[:, k, :k])
            L[:, k + 1:, k] = off / L[:, k, k][:, None]
    y = np.zeros_like(r)
    for k in range(d):
        y[:, k] = (r[:, k] - np.einsum("bj,bj->b", L[:, k, :k], y[:, :k])) / L[:, k, k]
    return np.where(ok, np.einsum("bi,bi->b", y, y), np.inf)


def odometry_chi2(chain: Chain, loops: Loops) -> np.ndarray:
    """Step 1's ``chi2``, computed in the first frame: conjugating ``E = Z^-1 T_ij`` by
    the (fixed) ``X_j`` gives ``D^-1``, whose perturbation has covariance
    ``|C_j - C_i| + U``; the chi-square value is unchanged."""
    return mahalanobis_sq(chain.path(loops.i, loops.j) + loops.U, lie.log(chain.dim, loops.D))


# ------------------------------------------------------------------------------ pairwise
def pair_chi2(chain: Chain, loops: Loops, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Step 2's ``chi2`` of the pairs ``(a[k], b[k])`` (indices into ``loops``).

    The module doc's formula conjugated by the fixed ``X_ia`` (which leaves the
    chi-square value unchanged): ``X_ia E_ab X_ia^-1 = D_a D_b^-1``, ``A4 -> I``,
    ``A2 -> Ad(D_b)``, ``A1 -> Ad(D_b) Ad(X_ja)``, ``A3 -> -Ad(D_b) Ad(X_jb)``, so

        S = Ad(D_b) (W_a + P2) Ad(D_b)^T + U_b + P4 + Ad(D_b) O + O Ad(D_b)^T

    with ``P2 = |C_jb - C_ja|``, ``P4 = |C_ia - C_ib|`` (the two odometry paths) and ``O``
    the signed cumulative covariance over the edges both paths cross."""
    dim, C = chain.dim, chain.C
    ia, ja, ib, jb = loops.i[a], loops.j[a], loops.i[b], loops.j[b]
    lo2, hi2, lo4, hi4 = np.minimum(ja, jb), np.maximum(ja, jb), np.minimum(ia, ib), np.maximum(ia, ib)
    lo, hi = np.maximum(lo2, lo4), np.maximum(np.minimum(hi2, hi4), np.maximum(lo2, lo4))
    sign = (np.sign(jb - ja) * np.sign(ia - ib)).astype(float)
    Ad = loops.ad[b]
    ADO = Ad @ (sign[:, None, None] * (C[hi] - C[lo]))
    S = _sandwich(Ad, loops.W[a] + C[hi2] - C[lo2]) + loops.U[b] + C[hi4] - C[lo4]
    S += ADO + np.swapaxes(ADO, -1, -2)
    E = lie.compose(dim, loops.D[a], lie.inverse(dim, loops.D[b]))
    return mahalanobis_sq(S, lie.log(dim, E))


def _pairs(n: int, start: int, stop: int) -> tuple[np.ndarray, np.ndarray]:
    """Every pair ``(a, b)``, ``start <= a < stop``, ``a < b < n``."""
    rows = np.arange(start, stop)
    sizes = n - 1 - rows
    a = np.repeat(rows, sizes)
    first = np.cumsum(sizes) - sizes                  # where each row's run starts
    b = a + 1 + np.arange(a.size) - np.repeat(first, sizes)
    return a, b


def consistency_graph(chain: Chain, loops: Loops, threshold: float) -> np.ndarray:
    """Dense boolean adjacency of ``loops``: pairs whose cycle ``chi2 <= threshold``,
    computed in chunks of pairs (:data:`CHUNK_ELEMENTS`)."""
    n = loops.i.shape[0]
    adj = np.zeros((n, n), bool)
    per_chunk = max(1, CHUNK_ELEMENTS // loops.W.shape[-1] ** 2)
    row = 0
    while row < n - 1:
        # rows row..stop-1 against every later column, about per_chunk pairs
        counts = np.cumsum(np.arange(n - 1 - row, 0, -1))
        stop = row + 1 + int(np.searchsorted(counts, per_chunk))
        stop = min(stop, n - 1)
        a, b = _pairs(n, row, stop)
        ok = pair_chi2(chain, loops, a, b) <= threshold
        adj[a[ok], b[ok]] = True
        row = stop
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
def run(graph: PoseGraph, params: PcmParams | None = None) -> PcmResult:
    """PCM on ``graph`` (module doc): which loop closures to keep."""
    params = params or PcmParams()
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
    t2 = time.perf_counter()
    members, method, proven = max_clique(adj, params.clique)
    t3 = time.perf_counter()
    accepted = loops[cand[members]]
    keep = ~graph.loop_mask
    keep[accepted] = True
    return PcmResult(keep, loops, chi2, accepted, int(loops.size - cand.size),
                     int(np.count_nonzero(adj)) // 2, method, proven, t1 - t0, t2 - t1, t3 - t2)

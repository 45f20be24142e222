"""Initial guesses by composing relative measurements along a spanning tree.

Used for edge-only files (no vertex lines), for noise-free "ground-truth edge" files, and by
anything else that needs absolute poses from relative ones.  The tree prefers odometry
edges, so for an ordinary trajectory this is exactly "chaining odometry"; loop closures are
used only to reach poses the odometry does not connect.

Composition along the tree is done by pointer jumping: every pose holds its transform
relative to an ancestor and the ancestor pointer doubles each round, so a chain of n poses
takes ceil(log2 n) vectorized rounds instead of n Python steps.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse import csgraph

from rbench.numerics import lie
from rbench.graph.model import EdgeKind


class DisconnectedGraph(ValueError):
    """The edges leave some poses unreachable from the root (carries ``n_components``)."""

    def __init__(self, n_components: int, unreachable: np.ndarray):
        self.n_components = n_components
        self.unreachable = unreachable
        super().__init__(f"the edges split the poses into {n_components} disconnected parts")


def spanning_tree_parents(n: int, edge_i, edge_j, kind, root: int = 0):
    """Parent index and parent->child edge of every pose in a BFS spanning tree.

    Returns ``(parent, edge, forward)``: ``parent[root] = root``; ``edge[v]`` is the edge
    index joining v to its parent; ``forward[v]`` is True when that edge is stored as
    (parent, v).  Odometry edges are preferred (weight 1) over loop closures (weight 2).
    Raises :class:`DisconnectedGraph` if some pose is unreachable.
    """
    edge_i, edge_j = np.asarray(edge_i, np.int64), np.asarray(edge_j, np.int64)
    kind = np.asarray(kind)
    use = edge_i != edge_j                                     # priors do not connect poses
    idx = np.flatnonzero(use)
    a, b = np.minimum(edge_i[idx], edge_j[idx]), np.maximum(edge_i[idx], edge_j[idx])
    w = np.where(kind[idx] == EdgeKind.ODOMETRY, 1.0, 2.0)
    # one edge per unordered pair: the lightest, then the first in file order
    order = np.lexsort((idx, w, b, a))
    key = a[order] * n + b[order]
    first = np.ones(order.size, bool)
    first[1:] = key[1:] != key[:-1]
    pick = order[first]
    A = sp.coo_matrix((w[pick], (a[pick], b[pick])), shape=(n, n)).tocsr()
    tree = csgraph.minimum_spanning_tree(A)
    # edge lookup for tree arcs: sorted pair keys of the picked edges
    pair_key = a[pick] * n + b[pick]
    pair_edge = idx[pick]
    srt = np.argsort(pair_key)
    pair_key, pair_edge = pair_key[srt], pair_edge[srt]
    _, pred = csgraph.breadth_first_order(tree, root, directed=False, return_predecessors=True)
    unreachable = np.flatnonzero(pred < 0)
    unreachable = unreachable[unreachable != root]
    if unreachable.size:
        ncomp = csgraph.connected_components(A, directed=False)[0]
        raise DisconnectedGraph(int(ncomp), unreachable)
    parent = pred.astype(np.int64)
    parent[root] = root
    child = np.flatnonzero(np.arange(n) != root)
    p = parent[child]
    k = np.minimum(p, child) * n + np.maximum(p, child)
    e = pair_edge[np.searchsorted(pair_key, k)]
    edge = np.full(n, -1, np.int64)
    edge[child] = e
    forward = np.zeros(n, bool)
    forward[child] = edge_i[e] == p
    return parent, edge, forward


def compose_along_tree(dim: int, parent: np.ndarray, rel: np.ndarray, root_pose=None):
    """Absolute poses from each pose's transform relative to its parent.

    ``rel[v]`` is the pose of v in the frame of ``parent[v]`` (ignored for the root).
    Vectorized pointer jumping: O(n log depth) work, O(log depth) NumPy rounds.
    """
    n = parent.shape[0]
    anc = parent.copy()
    cur = rel.copy()
    root = np.flatnonzero(anc == np.arange(n))
    cur[root] = lie.identity(dim)
    while True:
        active = anc != anc[anc]
        if not np.any(active):
            break
        act = np.flatnonzero(active)
        cur[act] = lie.compose(dim, cur[anc[act]], cur[act])
        anc[act] = anc[anc[act]]
    # now every pose is expressed in its root's frame (roots point to themselves)
    nonroot = anc != np.arange(n)
    out = cur.copy()
    out[root] = lie.identity(dim) if root_pose is None else root_pose
    if root_pose is not None and np.any(nonroot):
        out[nonroot] = lie.compose(dim, np.broadcast_to(root_pose, cur[nonroot].shape),
                                   cur[nonroot])
    return out


def chain_odometry(dim: int, first: np.ndarray, steps: np.ndarray) -> np.ndarray:
    """Dead reckoning ``X_0 = first``, ``X_{k+1} = X_k * steps[k]``, vectorized.

    In 2D exactly by cumulative sums, ``theta_k = theta_0 + sum(dtheta)`` and
    ``t_k = t_0 + sum R(theta_i) dt_i``; in 3D by :func:`compose_along_tree` on the path.
    Angles are wrapped to [-pi, pi); quaternions are unit with ``qw >= 0``.
    """
    first = np.asarray(first, dtype=float)
    steps = np.asarray(steps, dtype=float).reshape(-1, lie.pose_size(dim))
    n = steps.shape[0] + 1
    if dim == 2:
        theta = np.empty(n)
        theta[0] = first[2]
        np.cumsum(steps[:, 2], out=theta[1:])
        theta[1:] += first[2]
        c, s = np.cos(theta[:-1]), np.sin(theta[:-1])
        inc = np.column_stack([c * steps[:, 0] - s * steps[:, 1],
                               s * steps[:, 0] + c * steps[:, 1]])
        out = np.empty((n, 3))
        out[0, :2] = first[:2]
        np.cumsum(inc, axis=0, out=out[1:, :2])
        out[1:, :2] += first[:2]
        out[:, 2] = lie.wrap_angle(theta)
        return out
    parent = np.maximum(np.arange(n) - 1, 0)
    rel = np.concatenate([lie.identity(3)[None], steps], axis=0)
    first_unit = np.concatenate([first[:3], lie.quat_normalize(first[3:])])
    return compose_along_tree(3, parent, rel, first_unit)


def chain_poses(dim: int, n: int, edge_i, edge_j, measurements, kind, root: int = 0,
                root_pose=None) -> np.ndarray:
    """Absolute poses ``(n, p)`` obtained by composing measurements along a spanning tree
    rooted at ``root`` (whose pose is ``root_pose``, identity by default).  When the tree is
    the path 0 -> 1 -> ... -> n-1 (an ordinary trajectory) this is :func:`chain_odometry`."""
    parent, edge, forward = spanning_tree_parents(n, edge_i, edge_j, kind, root)
    rel = np.tile(lie.identity(dim), (n, 1))
    child = np.flatnonzero(edge >= 0)
    z = np.asarray(measurements, float)[edge[child]]
    back = ~forward[child]
    if np.any(back):
        z[back] = lie.inverse(dim, z[back])
    rel[child] = z
    if root == 0 and np.array_equal(parent[1:], np.arange(n - 1)):
        first = lie.identity(dim) if root_pose is None else np.asarray(root_pose, float)
        return chain_odometry(dim, first, rel[1:])
    return compose_along_tree(dim, parent, rel, root_pose)

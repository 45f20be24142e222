"""Ground-truth trajectories in the layouts the public datasets ship them in.

Kinds (``kind`` argument and the registry's ``ground_truth.kind``):

``pose-table``
    Untagged rows, one pose per row: ``x y theta`` (row k is the pose with the k-th smallest
    id of the graph) or ``id x y theta``; in 3D ``x y z qx qy qz qw`` or ``id ...``.  Examples:
    ``manhattanOlson3500_nodes_groundTruth.dat``, ``ring_groundTruth_poses.txt``, the gtsam
    wheel's ``ISAM2_GT_city10000.txt``.
``graph``
    A tagged g2o/TORO file of noise-free data.  Its vertices are the ground truth if it has
    any, otherwise its (noise-free) edges are chained along a spanning tree.  Examples:
    ``sphere2500_groundtruth.txt``, ``city10000_groundtruth.txt``, ``ring_groundTruth.g2o``.
``edge-table``
    Untagged noise-free edges ``i j dx dy dtheta ...`` (extra columns ignored), chained.
    Examples: ``manhattanOlson3500_edges_groundTruth.dat``, ``ring_groundTruth_edges.txt``.
``tum``
    A TUM trajectory ``t x y z qx qy qz qw`` whose timestamps are vertex ids (what
    ``rbench run -o`` writes); for a 2D graph every pose must be planar (z = 0, rotation
    about z only).
``auto``
    Tagged lines -> ``graph``; 8 columns on a 2D graph -> ``tum``; otherwise ``pose-table``
    (a 3D TUM file with vertex-id timestamps *is* an id + pose table).

Whatever the layout, the result is an ``(n, 3)``/``(n, 7)`` array aligned with the graph's
vertex ids, expressed in a frame whose first pose is the file's own first pose.
"""
from __future__ import annotations

import os

import numpy as np

from rbench.numerics import lie
from rbench.errors import FormatError
from rbench.graph.spanning_tree import DisconnectedGraph, chain_poses
from rbench.graph.model import PoseGraph, classify_edges
from rbench.graph.io import reader
from rbench.graph.io.text import TagRows, first_duplicate, read_text, split_lines, to_floats

KINDS = ("pose-table", "graph", "edge-table", "tum", "auto")


def load_ground_truth(path: str | os.PathLike, graph: PoseGraph, kind: str) -> np.ndarray:
    """Ground-truth poses for ``graph`` from ``path`` (see module doc for ``kind``)."""
    if kind not in KINDS:
        raise FormatError(str(path), None, f"unknown ground-truth kind {kind!r}; use one of "
                                           f"{', '.join(KINDS)}")
    name, text = read_text(path)
    if kind == "auto":
        kind = _detect_kind(text, graph.dim)
    if kind == "graph":
        gt = reader.load(path)
        return _align(str(path), graph, gt.ids, gt.poses, gt.dim)
    rows = _untagged_rows(name, text)
    if kind == "tum":
        return _tum(name, rows, graph)
    if kind == "pose-table":
        return _pose_table(name, rows, graph)
    return _edge_table(name, rows, graph)


def _detect_kind(text: str, dim: int) -> str:
    for line in split_lines(text):
        f = line.split()
        if not f or f[0].startswith("#"):
            continue
        if f[0][:1].isalpha():
            return "graph"
        return "tum" if dim == 2 and len(f) == 8 else "pose-table"
    return "pose-table"


def _tum(name: str, rows: TagRows, graph: PoseGraph) -> np.ndarray:
    if len(rows.fields[0]) != 8:
        raise FormatError(name, rows.lines[0], "a TUM line has 8 numbers (t x y z qx qy qz "
                                               f"qw), found {len(rows.fields[0])}")
    vals = to_floats(name, rows, slice(0, 8), "TUM pose")
    stamps = vals[:, 0]
    bad = np.flatnonzero(stamps != np.round(stamps))
    if bad.size:
        raise FormatError(name, rows.lines[int(bad[0])], "the timestamp is not a vertex id "
                                                         "(an integer)")
    q = lie.quat_normalize(vals[:, 4:8])
    poses = np.concatenate([vals[:, 1:4], q], axis=1)
    if graph.dim == 2:
        tilt = np.abs(vals[:, 3]) + np.linalg.norm(q[:, :2], axis=1)
        bad = np.flatnonzero(tilt > 1e-9)
        if bad.size:
            raise FormatError(name, rows.lines[int(bad[0])], "not a planar pose (z or "
                                                             "roll/pitch non-zero) for a 2D graph")
        poses = np.column_stack([vals[:, 1], vals[:, 2], 2.0 * np.arctan2(q[:, 2], q[:, 3])])
        poses[:, 2] = lie.wrap_angle(poses[:, 2])
    return _align(name, graph, stamps.astype(np.int64), poses, graph.dim)


def attach_ground_truth(graph: PoseGraph, path, kind: str) -> PoseGraph:
    """``graph`` with ``ground_truth`` loaded from ``path``."""
    gt = load_ground_truth(path, graph, kind)
    meta = dict(graph.meta, ground_truth={"file": os.path.basename(str(path)), "kind": kind})
    return graph.replace(ground_truth=gt, meta=meta)


def _untagged_rows(name: str, text: str) -> TagRows:
    rows = TagRows("row")
    for lineno, raw in enumerate(split_lines(text), start=1):
        s = raw.strip()
        if not s or s[0] == "#":
            continue
        rows.lines.append(lineno)
        rows.fields.append(s.split())
        rows.flagged.append(False)
    if not rows.lines:
        raise FormatError(name, None, "empty ground-truth file")
    counts = {len(f) for f in rows.fields}
    if len(counts) > 1:
        first = len(rows.fields[0])
        k = next(i for i, f in enumerate(rows.fields) if len(f) != first)
        raise FormatError(name, rows.lines[k], f"row has {len(rows.fields[k])} columns, the "
                                               f"first row {first}")
    return rows


def _pose_table(name: str, rows: TagRows, graph: PoseGraph) -> np.ndarray:
    ncol = len(rows.fields[0])
    p = lie.pose_size(graph.dim)
    if ncol not in (p, p + 1):
        raise FormatError(name, rows.lines[0], f"a {graph.dim}D pose table needs {p} columns "
                                               f"(pose) or {p + 1} (id + pose), found {ncol}")
    vals = to_floats(name, rows, slice(0, ncol), "pose")
    if ncol == p:
        if vals.shape[0] != graph.n_poses:
            raise FormatError(name, None, f"{vals.shape[0]} poses for a graph of "
                                          f"{graph.n_poses} poses")
        return vals
    ids = vals[:, 0]
    not_id = (ids != np.round(ids)) | (np.abs(ids) >= 2.0**63)  # int64 ids only
    if np.any(not_id):
        raise FormatError(name, rows.lines[int(np.flatnonzero(not_id)[0])],
                          "first column (id) is not an integer")
    ids = ids.astype(np.int64)
    dup = first_duplicate(ids)
    if dup is not None:
        a, b = dup
        raise FormatError(name, rows.lines[b], f"duplicate vertex id {ids[b]} (first on line "
                                               f"{rows.lines[a]})")
    return _align(name, graph, ids, vals[:, 1:], graph.dim)


def _edge_table(name: str, rows: TagRows, graph: PoseGraph) -> np.ndarray:
    p = lie.pose_size(graph.dim)
    if graph.dim != 2:
        raise FormatError(name, None, "edge tables are only read for 2D graphs")
    if len(rows.fields[0]) < 2 + p:
        raise FormatError(name, rows.lines[0], f"an edge row needs i j and {p} pose values")
    vals = to_floats(name, rows, slice(0, 2 + p), "edge")
    ij = vals[:, :2]
    if np.any(ij != np.round(ij)):
        raise FormatError(name, None, "edge ids are not integers")
    ij = ij.astype(np.int64)
    ids = np.unique(ij)
    idx = np.searchsorted(ids, ij)
    kind = classify_edges(ij[:, 0], ij[:, 1])
    try:
        with np.errstate(over="ignore", invalid="ignore"):  # checked below
            poses = chain_poses(graph.dim, ids.size, idx[:, 0], idx[:, 1], vals[:, 2:], kind)
    except DisconnectedGraph as exc:
        raise FormatError(name, None, f"ground-truth edges do not connect all poses "
                                      f"({exc.n_components} parts)") from None
    if not np.all(np.isfinite(poses)):
        raise FormatError(name, None, "chaining the ground-truth edges overflows to infinity "
                                      "(measurements too large)")
    return _align(name, graph, ids, poses, graph.dim)


def _align(name: str, graph: PoseGraph, ids: np.ndarray, poses: np.ndarray, dim: int):
    if dim != graph.dim:
        raise FormatError(name, None, f"ground truth is {dim}D, the graph {graph.dim}D")
    order = np.argsort(ids)
    ids, poses = np.asarray(ids)[order], np.asarray(poses)[order]
    k = np.searchsorted(ids, graph.ids)
    ok = (k < ids.size) & (ids[np.minimum(k, ids.size - 1)] == graph.ids)
    if not np.all(ok):
        missing = graph.ids[~ok]
        raise FormatError(name, None, f"no ground truth for {missing.size} of the graph's poses "
                                      f"(first: id {int(missing[0])})")
    return poses[k]

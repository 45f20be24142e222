"""The instance a run solves, with what is known about it: its outlier labels, its
outlier-free ("clean") graph and the registry dataset it came from.

The same instance must give the same numbers whichever door it comes through, so a file
is traced back to its source the way the in-memory run knows it:

* **labels** (``Instance.labels``): ``injected`` (in memory), ``file-markers`` (the
  ``# rbench:outlier`` comments ``rbench inject`` writes), ``sidecar`` (``FILE.json``
  beside the file, written by ``rbench inject``), ``user-file`` (``--labels``),
  ``dataset`` (an unmodified registry dataset: no outliers by definition) or ``none``
  (unknown: precision/recall are null).
* **clean graph**: the registry dataset in memory; for a labelled file, the file without
  its labelled outliers.  When that clean content equals a registry dataset's (content
  hash without ground truth) -- or the sidecar names the dataset and its content matches
  -- the instance gets that dataset's ground truth and name (``source_dataset``), exactly
  as the in-memory run has them.  When the sidecar's injection spec regenerates the
  file's outliers from that dataset, the regenerated in-memory instance is used (it
  equals the file to 1e-12; files written by rbench round-trip bit for bit).
* **connectivity**: every pose must be tied to the gauge (vertex 0, a fixed vertex or a
  prior) through edges; otherwise :class:`~rbench.errors.ConfigError` names the parts,
  unless ``allow_disconnected``.
"""
from __future__ import annotations

import dataclasses
import functools
import json
import os
from pathlib import Path

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from rbench.graph import registry
from rbench.errors import ConfigError, DatasetError, FormatError, RbenchError
from rbench.graph.model import EdgeKind, PoseGraph
from rbench.graph.outliers import OutlierSpec, inject

LABEL_KINDS = ("injected", "file-markers", "sidecar", "user-file", "dataset", "none")


@dataclasses.dataclass(frozen=True)
class Instance:
    """``graph`` is what is solved (ground truth attached when known); ``clean`` its
    outlier-free graph (None when unknown)."""

    graph: PoseGraph
    clean: PoseGraph | None
    labels: str
    source_dataset: str | None
    notes: tuple[str, ...] = ()

    @property
    def labelled(self) -> bool:
        return self.labels != "none"


def is_file_name(name: str) -> bool:
    """``name`` designates a file rather than a registry entry or generator."""
    if name.startswith("synthetic:"):
        return False
    p = Path(name)
    return bool(p.suffix) or os.sep in name or p.exists()


def build(dataset: str, outliers: OutlierSpec | None = None, labels: str | None = None,
          allow_disconnected: bool = False, read: dict | None = None,
          optimum=None) -> Instance:
    """The instance ``dataset`` (+ ``outliers`` injected, + ``labels`` file) designates.
    ``optimum(graph) -> poses``: the clean least-squares optimum, for outlier models that
    test their candidates against it (``OutlierSpec.consistent_with = "clean-optimum"``)."""
    read = read or {}
    if not is_file_name(dataset):
        if labels is not None:
            raise ConfigError(f"--labels: {dataset} is a registry dataset (labels are known: "
                              "none, plus any injected outliers)")
        clean = _load_named(dataset, tuple(sorted(read.items())))
        inst = Instance(clean, clean, "dataset", dataset)
    else:
        inst = _from_file(dataset, labels, read, optimum)
    if outliers is not None:
        if inst.graph.n_outliers:
            raise ConfigError(f"--outliers: {dataset} already holds {inst.graph.n_outliers} "
                              "labelled outliers; inject into the original graph")
        if inst.labels == "none":
            # the user declares the file outlier-free by corrupting it
            inst = dataclasses.replace(inst, clean=inst.graph)
        inst = dataclasses.replace(inst, graph=inject(inst.graph, outliers, optimum=optimum),
                                   labels="injected")
    if not allow_disconnected:
        check_connected(inst.graph)
    return inst


@functools.lru_cache(maxsize=4)
def _load_named(name: str, read: tuple) -> PoseGraph:
    """A registry dataset or generator, loaded once per process (graphs are immutable and
    registry files are verified by sha256; a sweep builds many instances of one dataset)."""
    return registry.load_dataset(name, **dict(read))


# ------------------------------------------------------------------------------ files
def _from_file(path: str, labels: str | None, read: dict, optimum=None) -> Instance:
    g = registry.load_dataset(path, **read)
    notes: list[str] = []
    sidecar = _sidecar(path)
    if labels is not None:
        g = apply_labels(g, read_labels(labels, g))
        kind = "user-file"
    elif sidecar is not None:
        mask = read_labels(str(Path(path).with_name(Path(path).name + ".json")), g)
        if g.n_outliers and not np.array_equal(mask, g.is_outlier):
            raise FormatError(path, None, "the outlier markers disagree with the sidecar "
                                          f"{Path(path).name}.json")
        g = apply_labels(g, mask)
        kind = "sidecar"
    elif g.n_outliers:
        kind = "file-markers"
    else:
        kind = "none"
    clean = g.replace(**_drop_outliers(g)) if kind != "none" else g
    match, how = _match_source(clean, sidecar, path)
    if match is None:
        if kind == "none":
            return Instance(g, None, "none", None, tuple(notes))
        return Instance(g, clean, kind, None, tuple(notes))
    src_name, src = match
    notes.append(how)
    if kind == "none":            # the file is an unmodified registry dataset
        kind = "dataset"
    # the file's edges are the source's plus the appended outliers, in the same order, so
    # per-edge parameters the file adds (Vertigo's switch priors) still apply
    keep = {k: g.meta[k] for k in ("vertigo",) if k in g.meta}
    solved = src.with_edges(*_outlier_edges(g), meta=dict(src.meta, file=str(path), **keep))
    if sidecar is not None and sidecar.get("spec"):
        try:
            regen = inject(src, OutlierSpec.from_dict(sidecar["spec"]), optimum=optimum)
        except RbenchError:
            regen = None
        if regen is not None and same_content(regen, solved):
            solved = regen.replace(meta=dict(regen.meta, file=str(path)))
    return Instance(solved.replace(name=g.name), src, kind, src_name, tuple(notes))


def _drop_outliers(g: PoseGraph) -> dict:
    keep = ~g.is_outlier
    return {"edge_i": g.edge_i[keep], "edge_j": g.edge_j[keep],
            "measurements": g.measurements[keep], "information": g.information[keep],
            "kind": g.kind[keep], "is_outlier": g.is_outlier[keep]}


def _outlier_edges(g: PoseGraph):
    o = g.is_outlier
    if o.any() and not o[np.argmax(o):].all():
        raise ConfigError(f"{g.name}: labelled outliers are interleaved with other edges; a "
                          "source dataset can only be matched when they follow every original "
                          "edge (as rbench inject and Vertigo write them)")
    return g.edge_i[o], g.edge_j[o], g.measurements[o], g.information[o], g.kind[o], g.is_outlier[o]


def _sidecar(path: str) -> dict | None:
    p = Path(path).with_name(Path(path).name + ".json")
    if not p.is_file():
        return None
    try:
        d = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise FormatError(str(p), None, f"not a readable rbench sidecar: {exc}") from None
    if not isinstance(d, dict) or "outliers" not in d:
        raise FormatError(str(p), None, "not an rbench sidecar (no 'outliers' list)")
    return d


def _match_source(clean: PoseGraph, sidecar: dict | None, path: str):
    """``((name, dataset graph), how)`` of the registry dataset whose content equals
    ``clean``, or ``(None, "")``."""
    h = clean.content_hash(ground_truth=False)
    named = sidecar.get("dataset") if sidecar else None
    if named:
        try:
            src = registry.load_dataset(named)
        except RbenchError:
            src = None                     # e.g. a file path from another directory
        if src is not None:
            if src.content_hash(ground_truth=False) == h or same_content(src, clean):
                return (named, src), f"source {named} named by the sidecar, content verified"
            raise DatasetError(f"{path}: its sidecar names the source {named!r}, but the file "
                               "without its labelled outliers differs from that dataset")
    for name, entry in registry.load_registry().items():
        if entry.dim != clean.dim or (entry.poses is not None and entry.poses != clean.n_poses) \
                or (entry.edges is not None and entry.edges != clean.n_edges):
            continue
        if entry.poses is None and not entry.synthetic:
            continue
        if registry.availability(entry) in ("missing", "fetchable", "wrong-file"):
            continue
        try:
            src = registry.load_entry(entry)
        except RbenchError:
            continue
        if src.n_poses == clean.n_poses and src.content_hash(ground_truth=False) == h:
            return (name, src), f"content equals registry dataset {name}"
    return None, ""


def same_content(a: PoseGraph, b: PoseGraph, rtol: float = 1e-12) -> bool:
    """Same topology and labels, numbers equal to ``rtol`` (ground truth ignored)."""
    exact = ("dim", "ids", "edge_i", "edge_j", "kind", "is_outlier", "fixed")
    if a.dim != b.dim or a.n_poses != b.n_poses or a.n_edges != b.n_edges:
        return False
    if not all(np.array_equal(getattr(a, f), getattr(b, f)) for f in exact[1:]):
        return False
    for f in ("poses", "measurements", "information"):
        x, y = getattr(a, f), getattr(b, f)
        scale = max(float(np.max(np.abs(x), initial=0.0)), 1e-300)
        if np.max(np.abs(x - y), initial=0.0) > rtol * scale:
            return False
    return True


# ------------------------------------------------------------------------------ labels
def read_labels(path: str, graph: PoseGraph) -> np.ndarray:
    """Outlier mask of ``graph``'s edges from a labels file:

    * rbench's sidecar JSON (``{"outliers": [[edge, id_i, id_j], ...]}``; the ids are
      checked against the edge);
    * a JSON list of edge indices or of ``[id_i, id_j]`` pairs;
    * text, one outlier per line (``#`` comments): ``edge``, ``id_i id_j``, or
      ``n id_i id_j`` (the last two columns are the ids: Vertigo's ``.outliers.txt``).

    An id pair must name exactly one edge of the graph (either direction); with ``n id_i
    id_j`` on a Vertigo switchable / max-mixture file, n (the file line) picks among
    edges sharing the pair."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"--labels {path}: {exc.strerror or exc}") from None
    rows: list[tuple[int | None, list]] = []      # (line, values)
    stripped = text.lstrip()
    if stripped[:1] in ("{", "["):
        try:
            data = json.loads(text)
        except ValueError as exc:
            raise FormatError(path, getattr(exc, "lineno", None), f"invalid JSON: {exc}") from None
        items = data.get("outliers") if isinstance(data, dict) else data
        if not isinstance(items, list):
            raise FormatError(path, None, "expected a list of outliers (or an rbench sidecar)")
        for it in items:
            rows.append((None, it if isinstance(it, list) else [it]))
    else:
        for lineno, line in enumerate(text.splitlines(), 1):
            s = line.split("#", 1)[0].split()
            if s:
                rows.append((lineno, s))
    mask = np.zeros(graph.n_edges, bool)
    pair_index = _pair_index(graph)
    for lineno, vals in rows:
        # a text line's location is FormatError's path:line; a JSON entry names itself
        where = f"entry {vals!r}: " if lineno is None else ""
        try:
            ints = [int(v) if not isinstance(v, float) or v == int(v) else None for v in vals]
        except (TypeError, ValueError):
            ints = [None]
        if None in ints or len(ints) not in (1, 2, 3):
            raise FormatError(path, lineno, f"{where}expected an edge index, an id pair or "
                                            "n id_i id_j (integers)")
        if len(ints) == 1 or (len(ints) == 3 and lineno is None):
            k = ints[0]
            if not 0 <= k < graph.n_edges:
                raise FormatError(path, lineno, f"{where}edge {k} does not exist (the graph "
                                                f"has {graph.n_edges} edges)")
            if len(ints) == 3 and (int(graph.ids[graph.edge_i[k]]), int(graph.ids[graph.edge_j[k]])) \
                    != (ints[1], ints[2]):
                raise FormatError(path, lineno, f"{where}edge {k} joins ids "
                                                f"{int(graph.ids[graph.edge_i[k]])}-"
                                                f"{int(graph.ids[graph.edge_j[k]])}, not "
                                                f"{ints[1]}-{ints[2]}")
        else:
            a, b = ints[-2:]
            hits = pair_index.get((min(a, b), max(a, b)), [])
            if len(hits) > 1 and len(ints) == 3:
                hits = _at_line(graph, hits, ints[0])
            if len(hits) != 1:
                raise FormatError(path, lineno, f"{where}{len(hits)} edges join ids {a} and "
                                                f"{b}; give edge indices instead" if hits else
                                  f"{where}no edge joins ids {a} and {b}")
            k = hits[0]
        if graph.kind[k] != EdgeKind.LOOP:
            kind = "a prior" if graph.kind[k] == EdgeKind.PRIOR else "an odometry edge"
            raise FormatError(path, lineno, f"{where}edge {k} (ids "
                                            f"{int(graph.ids[graph.edge_i[k]])}-"
                                            f"{int(graph.ids[graph.edge_j[k]])}) is {kind}: "
                                            "only loop closures can be labelled outliers")
        mask[k] = True
    return mask


def _at_line(g: PoseGraph, hits: list[int], line: int) -> list[int]:
    """The edges of ``hits`` read from file line ``line`` (Vertigo's ``.outliers.txt``
    gives the line of each outlier; its local outliers can repeat an id pair), when the
    reader kept the lines of those edges (its switchable / max-mixture edges)."""
    v = g.meta.get("vertigo")
    if v is None:
        return hits
    at = {int(e): int(ln) for e, ln in zip(v.edges, v.lines)}
    return [k for k in hits if at.get(k) == line] or hits


def _pair_index(g: PoseGraph) -> dict[tuple[int, int], list[int]]:
    a, b = g.ids[g.edge_i], g.ids[g.edge_j]
    lo, hi = np.minimum(a, b).tolist(), np.maximum(a, b).tolist()
    out: dict[tuple[int, int], list[int]] = {}
    for k, key in enumerate(zip(lo, hi)):
        out.setdefault(key, []).append(k)
    return out


def apply_labels(g: PoseGraph, mask: np.ndarray) -> PoseGraph:
    """``g`` with ``is_outlier = mask``; labelled outliers count as loop closures (the
    reader's rule for marked edges)."""
    kind = g.kind.copy()
    kind[mask & (kind != EdgeKind.PRIOR)] = EdgeKind.LOOP
    return g.replace(is_outlier=mask, kind=kind)


# ------------------------------------------------------------------------------ gauge
def check_connected(g: PoseGraph) -> None:
    """Raise ConfigError unless every pose is reachable through edges from an anchored
    pose (vertex 0, a fixed vertex, or one with a prior edge)."""
    n = g.n_poses
    if n == 0:
        return
    use = g.edge_i != g.edge_j
    A = coo_matrix((np.ones(int(use.sum())), (g.edge_i[use], g.edge_j[use])), shape=(n, n))
    ncomp, label = connected_components(A, directed=False)
    if ncomp == 1:
        return
    anchors = {0, *g.fixed.tolist(), *g.edge_i[~use].tolist()}
    anchored = {int(label[a]) for a in anchors}
    free = np.flatnonzero(~np.isin(label, list(anchored)))
    if free.size == 0:
        return
    sizes = np.bincount(label, minlength=ncomp)
    parts = []
    lone = free[sizes[label[free]] == 1]
    if lone.size:
        parts.append(f"{lone.size} poses without any edge ({_id_span(g.ids[lone])})")
    groups = [c for c in np.unique(label[free]) if sizes[c] > 1]
    for c in groups[:5]:
        parts.append(f"a part of {sizes[c]} poses ({_id_span(g.ids[label == c])})")
    if len(groups) > 5:
        parts.append(f"{len(groups) - 5} more parts")
    main = int(label[0])
    raise ConfigError(
        f"{g.name or 'graph'}: {free.size} of {n} poses are not connected to the gauge "
        f"(the part holding pose id {int(g.ids[0])}, {sizes[main]} poses): "
        f"{'; '.join(parts)} -- a truncated file?  --allow-disconnected solves it "
        "anyway (those poses keep arbitrary values)")


def _id_span(ids: np.ndarray) -> str:
    if ids.size == 1:
        return f"id {int(ids[0])}"
    contiguous = ids.size == int(ids[-1]) - int(ids[0]) + 1
    return f"ids {int(ids[0])}..{int(ids[-1])}" + ("" if contiguous else " with gaps")

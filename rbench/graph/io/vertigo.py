"""Vertigo's robust g2o tags: switchable constraints and max-mixture loop closures.

Vertigo (Sünderhauf, OpenSLAM-org/openslam_vertigo) extends g2o with the edges of
switchable constraints (Sünderhauf & Protzel, IROS 2012) and of max-mixture (Olson &
Agarwal, RSS 2012); its ``datasets/generateDataset.py`` writes corrupted benchmark files
with them, which many users have.  The tags, as Vertigo's g2o types read them
(``src/g2o/*.cpp``):

========================  ==================================================================
tag                       fields after the tag
========================  ==================================================================
VERTEX_SWITCH             id value (the switch's initial value; ``VertexSwitchLinear::read``)
EDGE_SWITCH_PRIOR         id prior information (``EdgeSwitchPrior::read``: γ and 1/Ξ)
EDGE_SE2_SWITCHABLE       i j switch x y θ + 6 information (``EdgeSE2Switchable::read``)
EDGE_SE3_SWITCHABLE       i j switch x y z qx qy qz qw + 21 (``EdgeSE3Switchable::read``:
                          g2o's SE3Quat order, the quaternion normalised)
EDGE_SE2_MAXMIX           i j w x y θ + 6 (``EdgeSE2MaxMixture::read``: w scales the
                          information of the null hypothesis)
EDGE_SE3_MAXMIX           i j w x y z qx qy qz qw + 21 (what the generator writes for 3D
                          files with ``-m``; Vertigo has no g2o type for it)
========================  ==================================================================

rbench reads such a file as the plain g2o graph its robust edges stand for: every
switchable / max-mixture edge is an ordinary ``EDGE_SE2`` / ``EDGE_SE3:QUAT`` loop closure
(same measurement and information, same position in the edge order), switch vertices and
switch priors are not poses.  What the robust tags add is kept per edge in a
:class:`VertigoEdges` in ``graph.meta["vertigo"]``, where the switchable-constraints and
max-mixture methods find the file's switch priors and null-hypothesis scales.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from rbench.errors import FormatError
from rbench.graph.io.text import (TagRows, check_field_counts, first_duplicate, to_floats, to_ints)

SWITCH_VERTEX = "VERTEX_SWITCH"
SWITCH_PRIOR = "EDGE_SWITCH_PRIOR"
#: robust edge tag -> (plain tag it stands for, model, dimension)
ROBUST_EDGES = {
    "EDGE_SE2_SWITCHABLE": ("EDGE_SE2", "switchable", 2),
    "EDGE_SE3_SWITCHABLE": ("EDGE_SE3:QUAT", "switchable", 3),
    "EDGE_SE2_MAXMIX": ("EDGE_SE2", "max-mixture", 2),
    "EDGE_SE3_MAXMIX": ("EDGE_SE3:QUAT", "max-mixture", 3),
}
_PLAIN_FIELDS = {2: 11, 3: 30}      # fields of the plain edge after the tag


@dataclasses.dataclass(frozen=True, eq=False)
class VertigoEdges:
    """The robust edges of a Vertigo file and their parameters (arrays aligned with
    ``edges``, the edge indices in the graph).

    Attributes
    ----------
    model : {"switchable", "max-mixture"}
    edges : (k,) int64
        Graph edge indices of the switchable / max-mixture lines, in file order.
    lines : (k,) int64
        Their line numbers.
    switch_ids : (k,) int64
        Switchable: the switch vertex id of each edge (empty for max-mixture).
    switch_initial, switch_prior, switch_information : (k,) float64
        Switchable: the switch's ``VERTEX_SWITCH`` value, and its ``EDGE_SWITCH_PRIOR``
        value γ and information 1/Ξ (Ξ the prior's variance; Vertigo's generator writes
        γ = 1, 1/Ξ = 1/σ² with σ = ``--switchCov``, default 1).
    null_scale : (k,) float64
        Max-mixture: w, the null hypothesis's information as a multiple of the edge's
        (Vertigo's generator: ``--maxmixScale``, default 1e-11).
    """

    model: str
    edges: np.ndarray
    lines: np.ndarray
    switch_ids: np.ndarray
    switch_initial: np.ndarray
    switch_prior: np.ndarray
    switch_information: np.ndarray
    null_scale: np.ndarray

    def __str__(self) -> str:    # what ``rbench datasets info`` shows
        return f"{self.edges.size} {self.model} loop closures (Vertigo tags)"

    __repr__ = __str__

    def take(self, model: str, n_edges: int, defaults: dict[str, float]) -> dict[str, np.ndarray]:
        """Per-edge parameter arrays of length ``n_edges``: the file's values on its robust
        edges (when it holds ``model``), ``defaults`` elsewhere."""
        out = {k: np.full(n_edges, float(v)) for k, v in defaults.items()}
        if model == self.model:
            keep = self.edges < n_edges
            for k in out:
                out[k][self.edges[keep]] = getattr(self, k)[keep]
        return out


def split_rows(name: str, rows: dict[str, TagRows]) -> dict | None:
    """Take Vertigo's tags out of ``rows``: switch vertices and priors are removed, robust
    edges become rows of the plain edge tag they stand for (merged in line order with the
    file's plain edges).  Returns what :func:`edge_parameters` needs, or None for a file
    without Vertigo tags.  Malformed lines are :class:`FormatError` naming the line."""
    robust = [t for t in ROBUST_EDGES if t in rows]
    switch_tags = [t for t in (SWITCH_VERTEX, SWITCH_PRIOR) if t in rows]
    if not robust and not switch_tags:
        return None
    models = {ROBUST_EDGES[t][1] for t in robust}
    if len(models) > 1:
        line = max(min(rows[t].lines) for t in robust)
        raise FormatError(name, line, "mixes switchable and max-mixture edges; Vertigo files "
                                      "hold one kind")
    if not robust:
        t = switch_tags[0]
        raise FormatError(name, rows[t].lines[0], f"{t} without any switchable edge")
    model = models.pop()
    if model == "max-mixture" and switch_tags:
        t = switch_tags[0]
        raise FormatError(name, rows[t].lines[0], f"{t} in a file of max-mixture edges")
    lines, extra, plain_rows = [], [], {}
    for t in robust:
        plain, _, dim = ROBUST_EDGES[t]
        r = rows.pop(t)
        what = "i j switch" if model == "switchable" else "i j w"
        what += " x y theta + 6 information" if dim == 2 else " x y z qx qy qz qw + 21 information"
        check_field_counts(name, r, (_PLAIN_FIELDS[dim] + 1,), what)
        if model == "switchable":
            extra.append(to_ints(name, r, slice(2, 3), "switch id")[:, 0].astype(float))
        else:
            w = to_floats(name, r, slice(2, 3), "null-hypothesis scale w")[:, 0]
            bad = np.flatnonzero(~((w > 0) & (w < 1)))
            if bad.size:
                raise FormatError(name, r.lines[int(bad[0])], f"{t}: null-hypothesis scale w "
                                  f"= {float(w[bad[0]])!r} must lie in (0, 1)")
            extra.append(w)
        to_floats(name, r, slice(3, None), "measurement and information")   # names the line
        conv = TagRows(plain, list(r.lines), [f[:2] + f[3:] for f in r.fields], list(r.flagged))
        plain_rows.setdefault(plain, []).append(conv)
        lines.append(np.asarray(r.lines, np.int64))
    for plain, parts in plain_rows.items():
        if plain in rows:
            parts.append(rows[plain])
        rows[plain] = _merge_same_tag(plain, parts)
    lines_a, extra_a = np.concatenate(lines), np.concatenate(extra)
    o = np.argsort(lines_a, kind="stable")
    out = {"model": model, "lines": lines_a[o], "extra": extra_a[o]}
    if model == "switchable":
        out["switches"] = _switches(name, rows, out["lines"], out["extra"].astype(np.int64))
    return out


def _merge_same_tag(tag: str, parts: list[TagRows]) -> TagRows:
    if len(parts) == 1:
        return parts[0]
    items = sorted((ln, f, fl) for p in parts for ln, f, fl in zip(p.lines, p.fields, p.flagged))
    return TagRows(tag, [i[0] for i in items], [i[1] for i in items], [i[2] for i in items])


def _switches(name, rows, edge_lines, switch_of_edge):
    """``(initial, prior, information)`` per switchable edge from the switch vertices and
    priors; every switch has one vertex and one prior and serves one edge."""
    if SWITCH_VERTEX not in rows:
        raise FormatError(name, int(edge_lines[0]), f"switch {switch_of_edge[0]} has no "
                                                   f"{SWITCH_VERTEX} line")
    v = rows.pop(SWITCH_VERTEX)
    check_field_counts(name, v, (2,), "id value")
    vid = to_ints(name, v, slice(0, 1), "switch id")[:, 0]
    vval = to_floats(name, v, slice(1, 2), "switch value")[:, 0]
    vorder = _unique_ids(name, v, vid, SWITCH_VERTEX)
    if SWITCH_PRIOR not in rows:
        raise FormatError(name, v.lines[0], f"switch {vid[0]} has no {SWITCH_PRIOR} line")
    p = rows.pop(SWITCH_PRIOR)
    check_field_counts(name, p, (3,), "id prior information")
    pid = to_ints(name, p, slice(0, 1), "switch id")[:, 0]
    pval = to_floats(name, p, slice(1, 3), "prior and information")
    bad = np.flatnonzero(~(pval[:, 1] > 0))
    if bad.size:
        raise FormatError(name, p.lines[int(bad[0])], f"{SWITCH_PRIOR}: information "
                                                     f"{float(pval[bad[0], 1])!r} must be positive")
    porder = _unique_ids(name, p, pid, SWITCH_PRIOR)
    # priors name existing switches
    k = _lookup(vid, vorder, pid)
    if np.any(k < 0):
        b = int(np.flatnonzero(k < 0)[0])
        raise FormatError(name, p.lines[b], f"{SWITCH_PRIOR} refers to switch {pid[b]}, which "
                                            f"has no {SWITCH_VERTEX} line")
    # every switchable edge names a switch with a prior; no switch serves two edges
    kv, kp = _lookup(vid, vorder, switch_of_edge), _lookup(pid, porder, switch_of_edge)
    for arr, what in ((kv, SWITCH_VERTEX), (kp, SWITCH_PRIOR)):
        if np.any(arr < 0):
            b = int(np.flatnonzero(arr < 0)[0])
            raise FormatError(name, int(edge_lines[b]), f"switchable edge refers to switch "
                                                        f"{switch_of_edge[b]}, which has no "
                                                        f"{what} line")
    dup = first_duplicate(switch_of_edge)
    if dup is not None:
        a, b = dup
        raise FormatError(name, int(edge_lines[b]), f"switch {switch_of_edge[b]} already "
                          f"serves the switchable edge on line {edge_lines[a]}; rbench gives "
                          "every loop closure its own switch")
    used = np.zeros(vid.size, bool)
    used[kv] = True
    if not used.all():
        b = int(np.flatnonzero(~used)[0])
        raise FormatError(name, v.lines[b], f"switch {vid[b]} serves no switchable edge")
    return {"ids": vid[kv], "initial": vval[kv], "prior": pval[kp, 0],
            "information": pval[kp, 1], "vertex_lines": np.asarray(v.lines, np.int64),
            "vertex_ids": vid}


def _unique_ids(name, r: TagRows, ids: np.ndarray, tag: str) -> np.ndarray:
    dup = first_duplicate(ids)
    if dup is not None:
        a, b = dup
        raise FormatError(name, r.lines[b], f"{tag}: duplicate switch id {ids[b]} (first on "
                                            f"line {r.lines[a]})")
    return np.argsort(ids, kind="stable")


def _lookup(ids: np.ndarray, order: np.ndarray, want: np.ndarray) -> np.ndarray:
    """Index into ``ids`` of each of ``want`` (-1 when absent)."""
    s = ids[order]
    k = np.minimum(np.searchsorted(s, want), s.size - 1)
    return np.where(s[k] == want, order[k], -1)


def edge_parameters(name: str, split: dict, edge_lines: list[int], pose_ids: np.ndarray
                    ) -> VertigoEdges:
    """The :class:`VertigoEdges` of a parsed file: ``edge_lines`` are the graph's edge
    lines in edge order, ``pose_ids`` its vertex ids (switch ids must not be pose ids)."""
    el = np.asarray(edge_lines, np.int64)
    edges = np.searchsorted(el, split["lines"])        # edge rows are in line order
    assert np.array_equal(el[edges], split["lines"])
    k = edges.size
    empty = np.zeros(0)
    if split["model"] == "switchable":
        sw = split["switches"]
        clash = np.isin(sw["vertex_ids"], pose_ids)
        if clash.any():
            b = int(np.flatnonzero(clash)[0])
            raise FormatError(name, int(sw["vertex_lines"][b]), f"{SWITCH_VERTEX} id "
                              f"{sw['vertex_ids'][b]} is also a pose id")
        return VertigoEdges("switchable", edges, split["lines"], sw["ids"], sw["initial"],
                            sw["prior"], sw["information"], empty)
    return VertigoEdges("max-mixture", edges, split["lines"], np.zeros(0, np.int64), empty,
                        empty, empty, split["extra"].astype(float).reshape(k))

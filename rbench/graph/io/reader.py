"""Reader for g2o and TORO/iSAM pose-graph files -> :class:`rbench.graph.model.PoseGraph`.

Supported tags (one family and one dimension per file):

=================  ======  ===========================================================
tag                family  fields after the tag
=================  ======  ===========================================================
VERTEX_SE2         g2o     id x y theta
EDGE_SE2           g2o     i j x y theta + 6 information (row-major upper triangle)
VERTEX_SE3:QUAT    g2o     id x y z qx qy qz qw
EDGE_SE3:QUAT      g2o     i j x y z qx qy qz qw + 21 information (upper triangle)
FIX                g2o     id [id ...]   (vertices held fixed)
VERTEX2            toro    id x y theta
EDGE2, ODOMETRY    toro    i j x y theta + 6 information (TORO or iSAM entry order)
VERTEX3            toro    id x y z roll pitch yaw
EDGE3              toro    i j x y z roll pitch yaw [+ 21 information (upper triangle)]
EQUIV              toro    id id   (see ``equiv``)
=================  ======  ===========================================================

Vertigo's switchable-constraint and max-mixture tags (``VERTEX_SWITCH``,
``EDGE_SWITCH_PRIOR``, ``EDGE_SE2_SWITCHABLE``, ``EDGE_SE3_SWITCHABLE``, ``EDGE_SE2_MAXMIX``,
``EDGE_SE3_MAXMIX``) are g2o tags too: see :mod:`rbench.graph.io.vertigo`.

TORO-family tags come in two dialects (see :mod:`rbench.graph.io.parametrization`): ``toro``
(information; 2D entries ``I11 I12 I22 I33 I13 I23``) and ``isam`` (upper-triangular
square-root information in g2o's entry order, on iSAM's additive error).  The dialect is
decided once per file: in 2D it is the entry order under which *every* edge's numbers form a
positive-definite matrix (both orders qualifying is an error asking for ``toro_dialect``);
in 3D files with ``VERTEX3`` lines are ``toro`` and edge-only files ``isam``.
``toro_dialect`` always overrides.
"""
from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np

from rbench.numerics import lie
from rbench.errors import FormatError
from rbench.graph.spanning_tree import DisconnectedGraph, chain_poses
from rbench.graph.model import EdgeKind, PoseGraph, classify_edges, information_problems
from rbench.graph.io import parametrization as P
from rbench.graph.io import vertigo
from rbench.graph.io.text import (TagRows, check_field_counts, decode, read_text, to_floats, to_ints, tokenize)
from rbench.graph.io.text import upper_to_matrix


@dataclasses.dataclass(frozen=True)
class TagSpec:
    family: str      # "g2o" | "toro"
    dim: int | None  # None for FIX/EQUIV
    role: str        # "vertex" | "edge" | "fix" | "equiv"


TAGS: dict[str, TagSpec] = {
    "VERTEX_SE2": TagSpec("g2o", 2, "vertex"),
    "EDGE_SE2": TagSpec("g2o", 2, "edge"),
    "VERTEX_SE3:QUAT": TagSpec("g2o", 3, "vertex"),
    "EDGE_SE3:QUAT": TagSpec("g2o", 3, "edge"),
    "FIX": TagSpec("g2o", None, "fix"),
    "VERTEX2": TagSpec("toro", 2, "vertex"),
    "EDGE2": TagSpec("toro", 2, "edge"),
    "ODOMETRY": TagSpec("toro", 2, "edge"),
    "VERTEX3": TagSpec("toro", 3, "vertex"),
    "EDGE3": TagSpec("toro", 3, "edge"),
    "EQUIV": TagSpec("toro", None, "equiv"),
    vertigo.SWITCH_VERTEX: TagSpec("g2o", None, "switch"),
    vertigo.SWITCH_PRIOR: TagSpec("g2o", None, "switch"),
    **{t: TagSpec("g2o", dim, "robust-edge") for t, (_, _, dim) in vertigo.ROBUST_EDGES.items()},
}

TORO_DIALECTS = ("toro", "isam")
EQUIV_MODES = ("ignore", "error")
INDEFINITE_MODES = ("error", "block-diagonal")


@dataclasses.dataclass(frozen=True)
class ReadOptions:
    """Options of :func:`load`.

    Attributes
    ----------
    toro_dialect : {"toro", "isam"} or None
        Entry order of 2D TORO-family information; None detects it (see module doc).
    skip_unknown : bool
        Skip lines with tags rbench does not read (landmarks, bearing-range, ...) instead of
        failing; the skipped tags and counts are recorded in ``meta["skipped_tags"]``.
    equiv : {"ignore", "error"}
        TORO ``EQUIV a b`` lines (HOG-Man's "a and b are the same place").  "ignore" keeps
        the graph as the edges define it (what GTSAM's reader does) and records the pairs
        in ``meta["equiv"]``; "error" refuses such files.

    indefinite : {"error", "block-diagonal"}
        What to do with an information matrix that is not positive definite.  "error"
        (default) names the line.  "block-diagonal" zeroes the translation-rotation cross
        terms of such matrices if that makes them positive definite -- the part of the
        matrix SE-Sync's reader uses; cubicle.g2o needs it (5021 of its 16869 edges have
        indefinite matrices with positive-definite diagonal blocks).  The number repaired
        is recorded in ``meta["information_repaired"]``.
    """

    toro_dialect: str | None = None
    skip_unknown: bool = False
    equiv: str = "ignore"
    indefinite: str = "error"


def load(source: str | os.PathLike, options: ReadOptions | None = None, **kw) -> PoseGraph:
    """Read a g2o or TORO/iSAM file.  Keyword arguments are :class:`ReadOptions` fields."""
    name, text = read_text(source)
    g = parse(text, name=name, options=options, **kw)
    return g.replace(name=Path(name).name)


def loads(text: str | bytes, name: str = "<string>", options: ReadOptions | None = None,
          **kw) -> PoseGraph:
    """Read a pose graph from a string (or bytes) with the same rules as :func:`load`."""
    if isinstance(text, bytes):
        text = decode(name, text)
    return parse(text, name=name, options=options, **kw)


def parse(text: str, name: str, options: ReadOptions | None = None, **kw) -> PoseGraph:
    opts = dataclasses.replace(options or ReadOptions(), **kw)
    if opts.toro_dialect not in (None,) + TORO_DIALECTS:
        raise FormatError(name, None, f"unknown toro_dialect {opts.toro_dialect!r}; "
                                      f"use one of {', '.join(TORO_DIALECTS)}")
    if opts.equiv not in EQUIV_MODES:
        raise FormatError(name, None, f"unknown equiv mode {opts.equiv!r}")
    if opts.indefinite not in INDEFINITE_MODES:
        raise FormatError(name, None, f"unknown indefinite mode {opts.indefinite!r}")
    rows, order = tokenize(name, text)
    meta: dict = {"source": name}
    unknown = [t for t in rows if t not in TAGS]
    if unknown:
        if not opts.skip_unknown:
            first = min((r.lines[0], t) for t, r in rows.items() if t not in TAGS)
            raise FormatError(name, first[0], f"unknown tag {first[1]!r} (rbench reads "
                              f"{', '.join(TAGS)}; skip_unknown=True / --skip-unknown "
                              "skips other lines, e.g. landmarks)")
        meta["skipped_tags"] = {t: len(rows[t].lines) for t in sorted(unknown)}
        for t in unknown:
            del rows[t]
    if not rows:
        raise FormatError(name, None, "empty file: no vertex or edge lines")
    family, dim = _family_and_dim(name, rows)
    meta["format"] = family
    robust_split = vertigo.split_rows(name, rows)    # Vertigo's tags -> plain edge rows
    vertices = [rows[t] for t in rows if TAGS[t].role == "vertex"]
    edges = [rows[t] for t in rows if TAGS[t].role == "edge"]
    if not edges and not vertices:
        raise FormatError(name, None, "no vertex or edge lines")

    # ---------------------------------------------------------------- vertices
    if vertices:
        vrows = vertices[0]
        vid, vpose = _parse_vertices(name, vrows, dim)
        order_v = np.argsort(vid, kind="stable")
        sid = vid[order_v]
        dup = np.flatnonzero(sid[1:] == sid[:-1])
        if dup.size:
            a, b = sorted((order_v[dup[0]], order_v[dup[0] + 1]))
            raise FormatError(name, vrows.lines[b], f"duplicate vertex id {vid[b]} "
                                                    f"(first defined on line {vrows.lines[a]})")
        ids, poses = sid, vpose[order_v]
    else:
        ids, poses = None, None

    # ---------------------------------------------------------------- edges
    if edges:
        erows = _merge_rows(edges)
        eid, meas, meas_params, info_upper, info_given = _parse_edges(
            name, erows, dim, family, opts, meta, has_vertices=bool(vertices))
    else:
        erows = TagRows("EDGE")
        eid = np.zeros((0, 2), np.int64)
        meas = np.zeros((0, lie.pose_size(dim)))
        meas_params = np.zeros((0, lie.tangent_size(dim)))
        info_upper, info_given = np.zeros((0, lie.tangent_size(dim) * (lie.tangent_size(dim) + 1) // 2)), True
    d = lie.tangent_size(dim)
    dialect = meta.get("toro_dialect")
    info_file = P.file_information(info_upper, d, dialect)
    bad = _not_positive_definite(info_file)
    if bad.size and opts.indefinite == "block-diagonal":
        info_file = _block_diagonal(info_file, bad, dim)
        meta["information_repaired"] = {"count": int(bad.size), "how": "block-diagonal"}
        bad = _not_positive_definite(info_file)
    if bad.size:
        k = int(bad[0])
        raise FormatError(name, erows.lines[k], f"{erows.tag}: information matrix is not "
                          "positive definite" + _dialect_note(meta)
                          + ("" if opts.indefinite != "error" else
                             "; indefinite='block-diagonal' / --indefinite block-diagonal "
                             "drops its translation-rotation cross terms"))
    info = P.to_tangent(info_file, dim, family, dialect, meas_params)
    # the conversion can underflow subnormal entries (0.25 * 5e-324 == 0)
    bad = _not_positive_definite(info) if info is not info_file else bad
    if bad.size:
        raise FormatError(name, erows.lines[int(bad[0])], f"{erows.tag}: information matrix "
                          "is not positive definite once converted to rbench's tangent "
                          "convention (entries underflow to zero or overflow)")

    if ids is None:
        ids = np.unique(eid)
    edge_idx = np.searchsorted(ids, eid)
    missing = (edge_idx >= ids.size) | (ids[np.minimum(edge_idx, ids.size - 1)] != eid)
    if np.any(missing):
        k, c = np.argwhere(missing)[0]
        raise FormatError(name, erows.lines[k], f"{erows.tag} refers to vertex {eid[k, c]}, "
                                                "which has no vertex line")
    kind = classify_edges(eid[:, 0], eid[:, 1]) if eid.size else np.zeros(0, np.int8)
    prior = np.flatnonzero(kind == EdgeKind.PRIOR)
    if prior.size:
        k = int(prior[0])
        raise FormatError(name, erows.lines[k], f"{erows.tag} joins vertex {eid[k, 0]} to itself")
    is_outlier = np.array(erows.flagged, dtype=bool)
    kind[is_outlier] = EdgeKind.LOOP
    if robust_split is not None:
        meta["vertigo"] = vertigo.edge_parameters(name, robust_split, erows.lines, ids)
        kind[meta["vertigo"].edges] = EdgeKind.LOOP     # Vertigo's robust edges close loops

    if poses is None:
        meta["initial_guess"] = "chained"
        try:
            with np.errstate(over="ignore", invalid="ignore"):  # checked just below
                poses = chain_poses(dim, ids.size, edge_idx[:, 0], edge_idx[:, 1], meas, kind)
        except DisconnectedGraph as exc:
            raise FormatError(name, None, f"edge-only file whose edges do not connect all "
                              f"poses ({exc.n_components} parts), so no initial guess can "
                              "be chained") from None
        if not np.all(np.isfinite(poses)):
            raise FormatError(name, None, "chaining the edges' measurements into an initial "
                              "guess overflows to infinity (measurements too large)")
    else:
        meta["initial_guess"] = "file"

    fixed = _parse_fixed(name, rows, ids)
    _parse_equiv(name, rows, ids, opts, meta)
    meta["information_given"] = bool(info_given)
    return PoseGraph(dim, ids, poses, edge_idx[:, 0], edge_idx[:, 1], meas, info, kind,
                     is_outlier, fixed=fixed, name=name, meta=meta)


# ------------------------------------------------------------------------------ pieces
def _family_and_dim(name: str, rows: dict[str, TagRows]) -> tuple[str, int]:
    fams = {TAGS[t].family for t in rows}
    if len(fams) > 1:
        by = {f: min(r.lines[0] for t, r in rows.items() if TAGS[t].family == f) for f in fams}
        late = max(by, key=by.get)
        tag = next(t for t, r in rows.items() if TAGS[t].family == late and r.lines[0] == by[late])
        raise FormatError(name, by[late], f"{tag} is a {late} tag but the file began with "
                                          f"{min(by, key=by.get)} tags; one format per file")
    dims = {TAGS[t].dim for t in rows if TAGS[t].dim is not None}
    if len(dims) > 1:
        first3 = min(r.lines[0] for t, r in rows.items() if TAGS[t].dim == 3)
        first2 = min(r.lines[0] for t, r in rows.items() if TAGS[t].dim == 2)
        raise FormatError(name, max(first2, first3), "mixes 2D and 3D tags; one dimension "
                                                     "per file")
    if not dims:
        raise FormatError(name, None, "no vertex or edge lines (only FIX/EQUIV)")
    vtags = [t for t in rows if TAGS[t].role == "vertex"]
    if len(vtags) > 1:
        raise FormatError(name, rows[vtags[1]].lines[0], f"two vertex tags {vtags}")
    return fams.pop(), dims.pop()


def _merge_rows(parts: list[TagRows]) -> TagRows:
    if len(parts) == 1:
        return parts[0]
    items = sorted((ln, f, fl, p.tag) for p in parts for ln, f, fl in zip(p.lines, p.fields, p.flagged))
    out = TagRows("/".join(sorted(p.tag for p in parts)))
    out.lines = [i[0] for i in items]
    out.fields = [i[1] for i in items]
    out.flagged = [i[2] for i in items]
    out.tags = [i[3] for i in items]  # type: ignore[attr-defined]
    return out


def _parse_vertices(name: str, r: TagRows, dim: int):
    if r.tag == "VERTEX_SE2":
        check_field_counts(name, r, (4,), "id x y theta")
        return to_ints(name, r, slice(0, 1), "vertex id")[:, 0], to_floats(name, r, slice(1, 4), "pose")
    if r.tag == "VERTEX2":
        check_field_counts(name, r, (4,), "id x y theta")
        return to_ints(name, r, slice(0, 1), "vertex id")[:, 0], to_floats(name, r, slice(1, 4), "pose")
    if r.tag == "VERTEX_SE3:QUAT":
        check_field_counts(name, r, (8,), "id x y z qx qy qz qw")
        pose = to_floats(name, r, slice(1, 8), "pose")
        _check_quaternions(name, r, pose[:, 3:])
        return to_ints(name, r, slice(0, 1), "vertex id")[:, 0], pose
    # VERTEX3: id x y z roll pitch yaw
    check_field_counts(name, r, (7,), "id x y z roll pitch yaw")
    v = to_floats(name, r, slice(1, 7), "pose")
    return to_ints(name, r, slice(0, 1), "vertex id")[:, 0], euler_pose_to_quat(v)


def euler_pose_to_quat(v: np.ndarray) -> np.ndarray:
    """``(m, 6)`` ``x y z roll pitch yaw`` -> ``(m, 7)`` ``x y z qx qy qz qw``."""
    q = lie.rotmat_to_quat(lie.euler_to_rotmat(v[:, 3], v[:, 4], v[:, 5]))
    return np.concatenate([v[:, :3], q], axis=1)


def _check_quaternions(name: str, r: TagRows, q: np.ndarray) -> None:
    n = np.linalg.norm(q, axis=1)
    bad = np.flatnonzero(np.abs(n - 1.0) > 1e-2)
    if bad.size:
        k = int(bad[0])
        raise FormatError(name, r.lines[k], f"{r.tag}: quaternion (qx qy qz qw) has norm "
                                            f"{n[k]:.6g}, expected 1")


def _parse_edges(name, r: TagRows, dim, family, opts: ReadOptions, meta, has_vertices):
    """Ids ``(m, 2)``, measurements ``(m, p)``, the file's measurement numbers ``(m, d)``,
    the information entries as a row-major upper triangle, and whether they were given."""
    d = lie.tangent_size(dim)
    nu = d * (d + 1) // 2
    if r.tag == "EDGE_SE2":
        check_field_counts(name, r, (11,), "i j x y theta + 6 information entries")
        meas = to_floats(name, r, slice(2, 5), "measurement")
        upper = to_floats(name, r, slice(5, 11), "information")
        params = meas
    elif r.tag == "EDGE_SE3:QUAT":
        check_field_counts(name, r, (30,), "i j x y z qx qy qz qw + 21 information entries")
        meas = to_floats(name, r, slice(2, 9), "measurement")
        _check_quaternions(name, r, meas[:, 3:])
        upper = to_floats(name, r, slice(9, 30), "information")
        params = np.zeros((meas.shape[0], d))  # not needed by the g2o conversion
    elif dim == 2:  # EDGE2 / ODOMETRY
        check_field_counts(name, r, (11,), "i j x y theta + 6 information entries")
        meas = to_floats(name, r, slice(2, 5), "measurement")
        raw = to_floats(name, r, slice(5, 11), "information")
        upper = _toro2d_dialect(name, r, raw, opts, meta)
        params = meas
    else:  # EDGE3
        _toro3d_dialect(opts, meta, has_vertices)
        n = check_field_counts(name, r, (8, 29), "i j x y z roll pitch yaw [+ 21 information]")
        v = to_floats(name, r, slice(2, 8), "measurement")
        meas, params = euler_pose_to_quat(v), v
        if n == 29:
            upper = to_floats(name, r, slice(8, 29), "information")
        else:
            upper = np.tile(np.eye(d)[np.triu_indices(d)], (v.shape[0], 1))
            meta["information_defaulted"] = "identity (EDGE3 lines carry no information)"
            ids = to_ints(name, r, slice(0, 2), "vertex id")
            return ids, meas, params, upper, False
    assert upper.shape[1] == nu
    return to_ints(name, r, slice(0, 2), "vertex id"), meas, params, upper, True


def _toro3d_dialect(opts: ReadOptions, meta, has_vertices: bool) -> None:
    """3D EDGE3 lines list the same 21 numbers in TORO/HOG-Man files (information) and iSAM
    files (square-root information); iSAM files have no vertex lines, TORO files do."""
    if opts.toro_dialect is not None:
        meta["toro_dialect"], meta["toro_dialect_rule"] = opts.toro_dialect, "given"
    elif has_vertices:
        meta["toro_dialect"] = "toro"
        meta["toro_dialect_rule"] = "3D file with VERTEX3 lines (iSAM files have none)"
    else:
        meta["toro_dialect"] = "isam"
        meta["toro_dialect_rule"] = "3D edge-only file (TORO/HOG-Man files have VERTEX3 lines)"


def _toro2d_dialect(name, r: TagRows, raw: np.ndarray, opts: ReadOptions, meta) -> np.ndarray:
    readings = {"toro": P.toro2d_entries_to_upper(raw), "isam": raw}
    if opts.toro_dialect is not None:
        meta["toro_dialect"] = opts.toro_dialect
        meta["toro_dialect_rule"] = "given"
        return readings[opts.toro_dialect]
    bad = {k: _not_positive_definite(upper_to_matrix(v, 3)) for k, v in readings.items()}
    ok = [k for k in TORO_DIALECTS if bad[k].size == 0]
    if len(ok) == 1:
        meta["toro_dialect"] = ok[0]
        meta["toro_dialect_rule"] = "the only entry order giving positive-definite information"
        return readings[ok[0]]
    if len(ok) == 2:
        if np.array_equal(readings["toro"], readings["isam"]):
            meta["toro_dialect"] = "toro"
            meta["toro_dialect_rule"] = "both orders give identical matrices"
            return readings["toro"]
        raise FormatError(name, None, f"{r.tag} information is positive definite in both the "
                          "TORO order (I11 I12 I22 I33 I13 I23) and the iSAM/g2o order "
                          "(I11 I12 I13 I22 I23 I33); say which with toro_dialect / "
                          "--toro-dialect {toro,isam}")
    best = min(TORO_DIALECTS, key=lambda k: bad[k].size)
    k = int(bad[best][0])
    n = raw.shape[0]
    raise FormatError(name, r.lines[k], f"{r.tag}: information matrix is not positive definite "
                      f"in either entry order (read in {best} order, which fits "
                      f"{n - bad[best].size} of {n} edges)")


_SYM_LIMIT = np.finfo(np.float64).max / 2


def _not_positive_definite(info: np.ndarray) -> np.ndarray:
    """:func:`information_problems`, except that matrices with entries above half the
    float64 maximum count as not positive definite instead of overflowing into inf and
    making ``eigvalsh`` raise LinAlgError."""
    huge = np.any(np.abs(info) > _SYM_LIMIT, axis=(1, 2))
    if not np.any(huge):
        return information_problems(info)
    keep = np.flatnonzero(~huge)
    bad = huge.copy()
    bad[keep[information_problems(info[keep])]] = True
    return np.flatnonzero(bad)


def _block_diagonal(info: np.ndarray, bad: np.ndarray, dim: int) -> np.ndarray:
    """Zero the translation-rotation cross blocks of the matrices ``bad``."""
    info = info.copy()
    t = dim  # translation block size
    info[bad, :t, t:] = 0.0
    info[bad, t:, :t] = 0.0
    return info


def _dialect_note(meta) -> str:
    return f" (read in {meta['toro_dialect']} order)" if "toro_dialect" in meta else ""


def _parse_fixed(name: str, rows: dict[str, TagRows], ids: np.ndarray) -> np.ndarray:
    r = rows.get("FIX")
    if r is None:
        return np.zeros(0, np.int64)
    out = []
    for ln, f in zip(r.lines, r.fields):
        if not f:
            raise FormatError(name, ln, "FIX needs at least one vertex id")
        for tok in f:
            try:
                v = int(tok)
            except ValueError:
                raise FormatError(name, ln, f"FIX: vertex id {tok!r} is not an integer") from None
            k = np.searchsorted(ids, v)
            if k >= ids.size or ids[k] != v:
                raise FormatError(name, ln, f"FIX refers to vertex {v}, which does not exist")
            out.append(k)
    return np.unique(np.array(out, np.int64))


def _parse_equiv(name: str, rows: dict[str, TagRows], ids: np.ndarray, opts: ReadOptions, meta):
    r = rows.get("EQUIV")
    if r is None:
        return
    if opts.equiv == "error":
        raise FormatError(name, r.lines[0], "EQUIV lines are not accepted (equiv='error')")
    check_field_counts(name, r, (2,), "id id")
    pairs = to_ints(name, r, slice(0, 2), "vertex id")
    meta["equiv"] = {"count": int(pairs.shape[0]), "handling": "ignored"}

"""Bad input to the pose-graph readers (rbench.graph.io) and the ground-truth reader
(rbench.graph.io.groundtruth): every class of malformed file raises FormatError naming the file,
the line and the problem; property tests feed the parsers random and mutated input and
check that nothing but FormatError escapes, and that g2o/TORO round trips are exact."""
from __future__ import annotations

import dataclasses
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, example, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from rbench.numerics import lie
from rbench.errors import DatasetError, FormatError
from rbench.graph.io import dumps, load, loads
from rbench.graph.io.groundtruth import load_ground_truth
from rbench.graph.io.text import split_lines
from rbench.graph.model import PoseGraph, information_problems

NAME = "bad.g2o"


# ============================================================================ dialects
def _upper(d: int, diag: str = "1") -> list[str]:
    return [diag if r == c else "0" for r in range(d) for c in range(r, d)]


@dataclasses.dataclass(frozen=True)
class Dialect:
    key: str
    family: str
    dim: int
    vtag: str
    etag: str
    pose_rest: tuple[str, ...]  # pose fields after x
    meas: tuple[str, ...]
    info: tuple[str, ...]       # identity, in the file's own entry order

    def vertex(self, i, x=None) -> list[str]:
        return [self.vtag, str(i), str(i if x is None else x), *self.pose_rest]

    def edge(self, i, j) -> list[str]:
        return [self.etag, str(i), str(j), *self.meas, *self.info]

    @property
    def n_pose(self) -> int:
        return 1 + len(self.pose_rest)


G2O2 = Dialect("g2o2", "g2o", 2, "VERTEX_SE2", "EDGE_SE2", ("0", "0"), ("1", "0", "0"),
               tuple(_upper(3)))
G2O3 = Dialect("g2o3", "g2o", 3, "VERTEX_SE3:QUAT", "EDGE_SE3:QUAT",
               ("0", "0", "0", "0", "0", "1"), ("1", "0", "0", "0", "0", "0", "1"),
               tuple(_upper(6)))
TORO2 = Dialect("toro2", "toro", 2, "VERTEX2", "EDGE2", ("0", "0"), ("1", "0", "0"),
                ("1", "0", "1", "1", "0", "0"))  # I11 I12 I22 I33 I13 I23
TORO3 = Dialect("toro3", "toro", 3, "VERTEX3", "EDGE3", ("0", "0", "0", "0", "0"),
                ("1", "0", "0", "0", "0", "0"), tuple(_upper(6)))
DIALECTS = (G2O2, G2O3, TORO2, TORO3)
OTHER_FAMILY = {"g2o2": TORO2, "g2o3": TORO3, "toro2": G2O2, "toro3": G2O3}
OTHER_DIM = {"g2o2": G2O3, "g2o3": G2O2, "toro2": TORO3, "toro3": TORO2}

# Layout of the base file (1-based line numbers):
#   1 comment, 2 blank, 3-5 vertices 0 1 2, 6-8 edges (0,1) (1,2) (0,2)
V0, V1, V2 = 3, 4, 5
E01, E12, E02 = 6, 7, 8


def base_lines(D: Dialect) -> list[list[str]]:
    return [["#", "rbench", "io-error", "test"], [],
            D.vertex(0), D.vertex(1), D.vertex(2),
            D.edge(0, 1), D.edge(1, 2), D.edge(0, 2)]


def text_of(lines: list[list[str]]) -> str:
    return "".join(" ".join(t) + "\n" for t in lines)


def setting(D: Dialect, line: int, pos: int, tok: str, lines=None) -> str:
    """The base file with token ``pos`` (0 = tag) of 1-based ``line`` replaced by ``tok``."""
    lines = [list(t) for t in (lines or base_lines(D))]
    lines[line - 1][pos] = tok
    return text_of(lines)


def pose_pos(D: Dialect, k: int) -> int:      # token index of the k-th pose field
    return 2 + k


def meas_pos(D: Dialect, k: int) -> int:
    return 3 + k


def info_pos(D: Dialect, k: int) -> int:
    return 3 + len(D.meas) + k


def inserted(D: Dialect, at: int, new: list[str]) -> str:
    lines = base_lines(D)
    lines.insert(at - 1, new)
    return text_of(lines)


# ============================================================================ the table
@dataclasses.dataclass
class Case:
    data: str | bytes
    line: int | None
    needles: tuple[str, ...]
    kw: dict = dataclasses.field(default_factory=dict)


def _per_dialect_cases():
    for D in DIALECTS:
        k = D.key
        nv = 1 + D.n_pose            # fields after the vertex tag
        ne = 2 + len(D.meas) + len(D.info)
        yield f"{k}-number-1.0.0", Case(setting(D, V1, pose_pos(D, 0), "1.0.0"), V1,
                                        ("'1.0.0'", "not a number", "pose", D.vtag))
        yield f"{k}-number-abc-measurement", Case(setting(D, E12, meas_pos(D, 1), "abc"), E12,
                                                  ("'abc'", "not a number", "measurement"))
        yield f"{k}-number-abc-information", Case(setting(D, E02, info_pos(D, 2), "abc"),
                                                  E02, ("'abc'", "not a number", "information"))
        yield f"{k}-vertex-id-1.5", Case(setting(D, V1, 1, "1.5"), V1,
                                         ("'1.5'", "not an integer", "vertex id"))
        yield f"{k}-edge-id-1.5", Case(setting(D, E12, 2, "1.5"), E12,
                                       ("'1.5'", "not an integer"))
        yield f"{k}-vertex-id-huge", Case(setting(D, V2, 1, str(2**70)), V2,
                                          (str(2**70), "too large"))
        # wrong field counts
        lines = base_lines(D)
        lines[V2 - 1] = lines[V2 - 1][:-1]
        yield f"{k}-fields-vertex-short", Case(text_of(lines), V2,
                                               ("fields", f"needs {nv}", f"found {nv - 1}"))
        lines = base_lines(D)
        lines[E12 - 1] = lines[E12 - 1] + ["1"]
        yield f"{k}-fields-edge-long", Case(text_of(lines), E12, ("fields", f"found {ne + 1}"))
        lines = base_lines(D)
        lines[V0 - 1] = [D.vtag]
        yield f"{k}-fields-vertex-bare-tag", Case(text_of(lines), V0, ("fields", "found 0"))
        # NaN / inf
        yield f"{k}-nan-pose", Case(setting(D, V1, pose_pos(D, 1), "nan"), V1,
                                    ("pose", "NaN or infinity"))
        yield f"{k}-inf-measurement", Case(setting(D, E12, meas_pos(D, 0), "-inf"), E12,
                                           ("measurement", "NaN or infinity"))
        yield f"{k}-nan-information", Case(setting(D, E02, info_pos(D, 0), "NaN"), E02,
                                           ("information", "NaN or infinity"))
        yield f"{k}-1e999-information", Case(setting(D, E01, info_pos(D, 0), "1e999"), E01,
                                             ("information", "NaN or infinity"))
        # not positive definite: entry 1 is I12 in every order used here -> eigenvalue -1
        yield f"{k}-not-pd-offdiag", Case(setting(D, E12, info_pos(D, 1), "2"), E12,
                                          ("information", "not positive definite"))
        yield f"{k}-not-pd-negative-diag", Case(setting(D, E02, info_pos(D, 0), "-1"), E02,
                                                ("not positive definite",))
        yield f"{k}-not-pd-huge", Case(setting(D, E12, info_pos(D, 0), "1.7e308"), E12,
                                       ("not positive definite",))
        # graph structure
        yield f"{k}-missing-vertex", Case(setting(D, E12, 2, "7"), E12,
                                          ("vertex 7", "no vertex line", D.etag))
        yield f"{k}-self-loop", Case(setting(D, E02, 2, "0"), E02,
                                     ("joins vertex 0 to itself",))
        yield f"{k}-duplicate-vertex", Case(inserted(D, 6, D.vertex(1, x=5)), 6,
                                            ("duplicate vertex id 1", f"line {V1}"))
        yield f"{k}-unknown-tag", Case(inserted(D, 6, ["LANDMARK", "3", "1", "2"]), 6,
                                       ("unknown tag 'LANDMARK'", "skip_unknown"))
        O = OTHER_FAMILY[k]
        yield f"{k}-mixed-family", Case(inserted(D, 6, O.vertex(9)), 6,
                                        (O.vtag, f"{O.family} tag", "one format per file"))
        O = OTHER_DIM[k]
        yield f"{k}-mixed-dimension", Case(inserted(D, 7, O.edge(0, 1)), 7,
                                           ("mixes 2D and 3D",))
        edge_only = text_of([D.edge(0, 1), D.edge(2, 3), D.edge(3, 4)])
        yield f"{k}-edge-only-disconnected", Case(edge_only, None,
                                                  ("edge-only", "2 parts",
                                                   "no initial guess can be chained"))
        big = list(D.edge(0, 1))
        big[meas_pos(D, 0)] = "1e308"
        big2 = list(big)
        big2[1:3] = ["1", "2"]
        yield f"{k}-edge-only-overflow", Case(text_of([big, big2]), None,
                                              ("overflows to infinity",))
    # 3D quaternions
    yield "g2o3-vertex-quaternion-norm-2", Case(setting(G2O3, V1, pose_pos(G2O3, 6), "2"), V1,
                                                ("quaternion", "norm 2", "expected 1"))
    lines = base_lines(G2O3)
    for p in range(3, 7):
        lines[E12 - 1][meas_pos(G2O3, p)] = "0"
    yield "g2o3-edge-quaternion-norm-0", Case(text_of(lines), E12, ("quaternion", "norm 0"))
    # a subnormal rotation block underflows to 0 in the tangent conversion (x 1/4)
    lines = base_lines(G2O3)
    lines[E12 - 1][info_pos(G2O3, 0):] = _upper(6, "5e-324")
    yield "g2o3-information-subnormal", Case(text_of(lines), E12,
                                             ("not positive definite", "tangent convention"))
    # toro EDGE3 layouts: 8 or 29, one per file
    lines = base_lines(TORO3)
    lines[E12 - 1] = lines[E12 - 1][:9]
    yield "toro3-edge3-mixed-layouts", Case(text_of(lines), E12,
                                            ("has 8 fields here but 29", f"line {E01}",
                                             "one layout per tag"))
    # FIX (g2o)
    for D in (G2O2, G2O3):
        yield f"{D.key}-fix-missing-vertex", Case(text_of(base_lines(D) + [["FIX", "0", "9"]]),
                                                  9, ("FIX refers to vertex 9", "not exist"))
        yield f"{D.key}-fix-not-integer", Case(text_of(base_lines(D) + [["FIX", "x"]]), 9,
                                               ("FIX", "'x'", "not an integer"))
        yield f"{D.key}-fix-empty", Case(text_of(base_lines(D) + [["FIX"]]), 9,
                                         ("at least one vertex id",))
    # TORO 2D dialects
    amb = text_of([TORO2.vertex(0), TORO2.vertex(1), TORO2.vertex(2),
                   TORO2.edge(0, 1)[:6] + AMBIGUOUS, TORO2.edge(1, 2)[:6] + AMBIGUOUS])
    yield "toro2-ambiguous-dialect", Case(amb, None, ("both", "toro_dialect", "EDGE2"))
    lines = base_lines(TORO2)
    # a negative diagonal entry in both readings: I22 (TORO order) and I22 (iSAM order)
    lines[E12 - 1][info_pos(TORO2, 0):] = ["1", "0", "-5", "-5", "0", "0"]
    neither = text_of(lines)
    yield "toro2-pd-in-neither-order", Case(neither, E12, ("not positive definite",
                                                           "either entry order"))
    # TORO-order identity entries read in the (given) iSAM order have I33 = 0
    yield "toro2-given-dialect-not-pd", Case(text_of(base_lines(TORO2)), E01,
                                             ("not positive definite", "isam order"),
                                             {"toro_dialect": "isam"})
    yield "toro2-odometry-tag-missing-vertex", Case(
        inserted(TORO2, 9, ["ODOMETRY", "2", "8", *TORO2.meas, *TORO2.info]), 9,
        ("vertex 8", "EDGE2/ODOMETRY"))
    yield "toro-equiv-refused", Case(text_of(base_lines(TORO2) + [["EQUIV", "0", "2"]]), 9,
                                     ("EQUIV",), {"equiv": "error"})
    yield "toro-equiv-bad-id", Case(text_of(base_lines(TORO2) + [["EQUIV", "0", "z"]]), 9,
                                    ("'z'", "not an integer"))
    # whole-file problems
    yield "empty", Case("", None, ("empty",))
    yield "whitespace-and-comments", Case("   \n# only a comment\n\t\n\n# rbench:outlier\n",
                                          None, ("empty",))
    yield "only-unknown-skipped", Case("LANDMARK 1 2 3\n", None, ("empty",),
                                       {"skip_unknown": True})
    yield "only-fix", Case("FIX 1\n", None, ("only FIX/EQUIV",))
    yield "binary-nul", Case(b"VERTEX_SE2 0 0 0 0\n\x00\x01\x02\x03", None,
                             ("binary", "NUL"))
    yield "binary-png", Case(b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR", None, ("binary",))
    yield "non-utf8", Case(b"VERTEX_SE2 0 0 0 0\r\n# caf\xe9\r\nVERTEX_SE2 1 0 0 0\n", 2,
                           ("not UTF-8",))
    yield "non-utf8-cr-line-ends", Case(b"VERTEX_SE2 0 0 0 0\r\r# \xff\r", 3, ("not UTF-8",))
    # line numbering: only \n, \r\n and \r end lines (regressions: str.splitlines also broke
    # lines at form feeds, \x1c-\x1e, \x85 and U+2028, turning comment text into lines)
    yield "form-feed-in-comment", Case("# page\x0cbreak\nVERTEX_SE2 0 0 0 x\n", 2,
                                       ("'x'", "not a number"))
    yield "u2028-in-comment", Case("# a\u2028b\x85c\x1ed\nVERTEX_SE2 0 0 0 0\n"
                                   "VERTEX_SE2 0 1 0 0\n", 3, ("duplicate vertex id 0",))
    yield "cr-line-ends", Case("VERTEX_SE2 0 0 0 0\rVERTEX_SE2 1 0 0 zz\r", 2, ("'zz'",))
    yield "utf8-bom-then-error", Case(b"\xef\xbb\xbfVERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 0 0 q\n",
                                      2, ("'q'", "not a number"))
    # options
    yield "unknown-toro-dialect", Case(text_of(base_lines(TORO2)), None,
                                       ("unknown toro_dialect 'foo'",), {"toro_dialect": "foo"})
    yield "unknown-equiv-mode", Case(text_of(base_lines(TORO2)), None, ("equiv",),
                                     {"equiv": "merge"})
    yield "unknown-indefinite-mode", Case(text_of(base_lines(G2O2)), None, ("indefinite",),
                                          {"indefinite": "clip"})


# entries positive definite both in the TORO order [[10,0,0],[0,1,1],[0,1,10]] and read as a
# row-major upper triangle (iSAM order) [[10,0,1],[0,10,0],[1,0,1]]: the dialect cannot be told
AMBIGUOUS = ["10", "0", "1", "10", "0", "1"]
CASES = dict(_per_dialect_cases())


def _check(exc: FormatError, path: str, case: Case):
    assert exc.path == path
    assert exc.line == case.line, exc
    for needle in case.needles:
        assert needle in exc.message, (needle, exc.message)
    where = f"{path}:{case.line}" if case.line is not None else path
    assert str(exc) == f"{where}: {exc.message}"


@pytest.mark.parametrize("case", list(CASES.values()), ids=list(CASES))
def test_bad_input_loads(case: Case):
    with pytest.raises(FormatError) as ei:
        loads(case.data, name=NAME, **case.kw)
    _check(ei.value, NAME, case)


@pytest.mark.parametrize("case", list(CASES.values()), ids=list(CASES))
def test_bad_input_load_names_the_file(case: Case, tmp_path):
    path = tmp_path / NAME
    data = case.data if isinstance(case.data, bytes) else case.data.encode("utf-8")
    path.write_bytes(data)
    with pytest.raises(FormatError) as ei:
        load(path, **case.kw)
    _check(ei.value, str(path), case)
    assert str(path) in str(ei.value)


def test_the_cases_are_valid_when_unbroken():
    """The base files parse, so every error above comes from the one broken thing."""
    for D in DIALECTS:
        g = loads(text_of(base_lines(D)), name=NAME)
        assert (g.dim, g.meta["format"]) == (D.dim, D.family)
        assert g.n_poses == 3 and g.n_edges == 3
        d = lie.tangent_size(D.dim)
        assert np.array_equal(g.information, np.tile(np.eye(d) * _tangent_scale(D), (3, 1, 1)))
        edge_only = loads(text_of([D.edge(0, 1), D.edge(1, 2), D.edge(2, 0)]), name=NAME)
        assert edge_only.meta["initial_guess"] == "chained"
    assert loads(b"\xef\xbb\xbf" + text_of(base_lines(G2O2)).encode(), name=NAME).n_poses == 3
    g = loads("# a\x0cb\nVERTEX_SE2 0 0 0 0\r\nVERTEX_SE2 1 0 0 0\rEDGE_SE2 0 1 1 0 0 "
              + " ".join(G2O2.info) + "\n", name=NAME)
    assert g.n_poses == 2 and g.n_edges == 1


def _tangent_scale(D: Dialect) -> np.ndarray:
    if D.key == "g2o3":  # g2o's quaternion-vector error: rotation block x 1/4
        s = np.array([1, 1, 1, 0.5, 0.5, 0.5])
        return s[:, None] * s[None, :]
    return np.ones((lie.tangent_size(D.dim),) * 2)


def test_skip_unknown_skips_and_records():
    for D in DIALECTS:
        text = CASES[f"{D.key}-unknown-tag"].data
        g = loads(text + "LANDMARK 1 2 3\nVERTEX_XY 4 5 6\n", name=NAME, skip_unknown=True)
        assert g.n_poses == 3 and g.n_edges == 3
        assert g.meta["skipped_tags"] == {"LANDMARK": 2, "VERTEX_XY": 1}


def test_toro_dialect_given_resolves_ambiguity():
    text = CASES["toro2-ambiguous-dialect"].data
    toro = loads(text, name=NAME, toro_dialect="toro")
    isam = loads(text, name=NAME, toro_dialect="isam")
    assert np.array_equal(toro.information[0], [[10, 0, 0], [0, 1, 1], [0, 1, 10]])
    assert not np.array_equal(isam.information[0], toro.information[0])
    assert isam.meta["toro_dialect"] == "isam"
    assert toro.meta["toro_dialect_rule"] == "given"
    # w10000-style entries are positive definite only in the TORO order: detected
    w = text_of([TORO2.vertex(0), TORO2.vertex(1),
                 TORO2.edge(0, 1)[:6] + ["100", "0", "100", "400", "0", "0"]])
    g = loads(w, name=NAME)
    assert g.meta["toro_dialect"] == "toro"
    assert np.array_equal(g.information[0], np.diag([100.0, 100.0, 400.0]))


def test_duplicate_vertex_message_names_both_lines():
    text = inserted(G2O2, 7, G2O2.vertex(0, x=3))  # vertex 0 on lines 3 and 7
    with pytest.raises(FormatError) as ei:
        loads(text, name=NAME)
    assert ei.value.line == 7 and "first defined on line 3" in ei.value.message


def test_missing_and_directory_paths(tmp_path):
    with pytest.raises(FormatError, match="no such file") as ei:
        load(tmp_path / "nope.g2o")
    assert ei.value.path == str(tmp_path / "nope.g2o") and ei.value.line is None
    with pytest.raises(FormatError, match="is a directory"):
        load(tmp_path)


def test_format_error_pickles_with_its_fields():
    import pickle
    e = pickle.loads(pickle.dumps(FormatError("a.g2o", 3, "boom")))
    assert (e.path, e.line, e.message, str(e)) == ("a.g2o", 3, "boom", "a.g2o:3: boom")


# ============================================================================ symmetry
def test_non_symmetric_information_is_rejected_by_the_model():
    """g2o/TORO store upper triangles, so files are symmetric by construction; the
    symmetry requirement is enforced where matrices enter rbench otherwise."""
    sym = np.diag([2.0, 3.0, 4.0])
    asym = sym.copy()
    asym[0, 1] = 0.5                 # positive definite as a quadratic form, not symmetric
    assert list(information_problems(np.stack([sym, asym, sym]))) == [1]
    assert list(information_problems(np.stack([sym, sym]))) == []
    nearly = sym.copy()
    nearly[0, 1] = nearly[1, 0] = 0.1
    nearly[1, 0] += 1e-12            # within rtol=1e-9 of the largest entry: accepted
    assert list(information_problems(nearly[None])) == []
    kw = dict(dim=2, ids=[0, 1], poses=np.zeros((2, 3)), edge_i=[0], edge_j=[1],
              measurements=np.zeros((1, 3)))
    PoseGraph.build(information=sym[None], **kw)
    with pytest.raises(DatasetError, match="symmetric positive definite"):
        PoseGraph.build(information=asym[None], **kw)


def test_reader_information_is_exactly_symmetric():
    text = setting(G2O2, E12, info_pos(G2O2, 1), "0.25")
    text = text.replace("EDGE_SE2 1 2 1 0 0 1 0.25 0 1 0 1", "EDGE_SE2 1 2 1 0 0 2 0.25 0.5 3 -0.75 4")
    info = loads(text, name=NAME).information[1]
    assert np.array_equal(info, [[2, 0.25, 0.5], [0.25, 3, -0.75], [0.5, -0.75, 4]])
    assert np.array_equal(info, info.T)


# ============================================================================ ground truth
def _graph2d() -> PoseGraph:
    return loads(text_of(base_lines(G2O2)), name=NAME)


GT_CASES = {
    "pose-table-columns": ("pose-table", "0 0 0 0 0\n1 0 0 0 0\n2 0 0 0 0\n", 1,
                           ("needs 3 columns", "or 4", "found 5")),
    "row-columns-differ": ("pose-table", "# gt\n0 0 0 0\n1 0 0\n2 0 0 0\n", 3,
                           ("3 columns", "first row 4")),
    "missing-id": ("pose-table", "0 0 0 0\n1 1 0 0\n5 2 0 0\n", None,
                   ("no ground truth", "1 of the graph's poses", "id 2")),
    "pose-count": ("pose-table", "0 0 0\n1 0 0\n", None, ("2 poses", "3 poses")),
    "not-a-number": ("pose-table", "0 0 0\n1 0 abc\n2 0 0\n", 2, ("'abc'", "not a number")),
    "nan": ("pose-table", "0 0 0\n1 0 0\n2 nan 0\n", 3, ("NaN or infinity",)),
    "id-not-integer": ("pose-table", "0 0 0 0\n1.5 0 0 0\n2 0 0 0\n", 2, ("not an integer",)),
    "id-beyond-int64": ("pose-table", "0 0 0 0\n1 0 0 0\n1e300 0 0 0\n", 3, ("not an integer",)),
    "duplicate-id": ("pose-table", "0 0 0 0\n1 0 0 0\n# c\n1 5 0 0\n2 0 0 0\n", 4,
                     ("duplicate vertex id 1", "line 2")),
    "empty": ("pose-table", "# nothing\n\n", None, ("empty ground-truth file",)),
    "binary": ("pose-table", b"0 0 0\n\x00", None, ("binary",)),
    "edge-table-short": ("edge-table", "0 1 1 0\n1 2 1 0\n", 1, ("needs i j and 3",)),
    "edge-table-disconnected": ("edge-table", "0 1 1 0 0\n2 3 1 0 0\n", None,
                                ("do not connect", "2 parts")),
    "edge-table-overflow": ("edge-table", "0 1 1e308 0 0\n1 2 1e308 0 0\n", None,
                            ("overflows",)),
    "edge-table-missing-id": ("edge-table", "0 1 1 0 0\n", None, ("id 2",)),
    "graph-bad": ("graph", "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 0 0\n", 2, ("fields",)),
    "graph-dimension": ("graph", text_of(base_lines(G2O3)), None, ("3D", "2D")),
    "unknown-kind": ("table", "0 0 0\n", None, ("unknown ground-truth kind",)),
}


@pytest.mark.parametrize("kind,data,line,needles", list(GT_CASES.values()), ids=list(GT_CASES))
def test_ground_truth_errors(kind, data, line, needles, tmp_path):
    path = tmp_path / "gt.txt"
    path.write_bytes(data if isinstance(data, bytes) else data.encode())
    with pytest.raises(FormatError) as ei:
        load_ground_truth(path, _graph2d(), kind)
    _check(ei.value, str(path), Case(data, line, needles))


def test_ground_truth_valid_tables(tmp_path):
    g = _graph2d()
    path = tmp_path / "gt.txt"
    path.write_text("2 2 0 0\n0 0 0 0\n1 1 0 0\n")
    assert np.array_equal(load_ground_truth(path, g, "pose-table"), g.poses)
    path.write_text("0 1 1 0 0 extra\n1 2 1 0 0 columns\n")  # extra columns ignored
    assert np.allclose(load_ground_truth(path, g, "edge-table"), g.poses)


# ============================================================================ fuzzing
KNOWN_TAGS = ("VERTEX_SE2", "EDGE_SE2", "VERTEX_SE3:QUAT", "EDGE_SE3:QUAT", "FIX", "VERTEX2",
              "EDGE2", "ODOMETRY", "VERTEX3", "EDGE3", "EQUIV")
JUNK_TAGS = ("LANDMARK", "VERTEX_XY", "EDGE_SE2_XY", "vertex_se2", "ÉDGE", "#", "VERTEX",
             "EDGE_SE3:QUAT\x0c", "\ufeffVERTEX_SE2", "PARAMS_SE3OFFSET")
JUNK_TOKENS = ("nan", "NaN", "-nan", "inf", "-inf", "+inf", "Infinity", "-", "+", "1e999",
               "-1e999", "1e308", "-1.7e308", "1.7976931348623157e308", "5e-324", "1e-320",
               str(2**63), str(-2**63 - 1), str(2**63 - 1), str(2**70), "9" * 40, "1" * 5000,
               "1.0.0", "abc", "0x10", "1_000", "١٢", "𝟏", "é", "∞", "1e", "--1", ".", "0",
               "-0", "1", "-1", "1.5", "#", "\x85", "\u2028", "\x0c")
# ideal layouts (id fields, float fields, information entries) of the known tags
LAYOUT = {"VERTEX_SE2": (1, 3, 0), "EDGE_SE2": (2, 3, 6), "VERTEX_SE3:QUAT": (1, 7, 0),
          "EDGE_SE3:QUAT": (2, 7, 21), "VERTEX2": (1, 3, 0), "EDGE2": (2, 3, 6),
          "ODOMETRY": (2, 3, 6), "VERTEX3": (1, 6, 0), "EDGE3": (2, 6, 21), "FIX": (2, 0, 0),
          "EQUIV": (2, 0, 0)}
GROUPS = (("VERTEX_SE2", "EDGE_SE2", "FIX"), ("VERTEX_SE3:QUAT", "EDGE_SE3:QUAT", "FIX"),
          ("VERTEX2", "EDGE2", "ODOMETRY", "EQUIV"), ("VERTEX3", "EDGE3", "EQUIV"))

junk_token = st.one_of(st.sampled_from(JUNK_TOKENS),
                       st.floats(allow_nan=True, allow_infinity=True).map(repr),
                       st.integers(-2**70, 2**70).map(str),
                       st.text(max_size=4))
small_float = st.one_of(st.integers(-3, 3).map(str),
                        st.floats(-10, 10, allow_nan=False).map(repr))


@st.composite
def plausible_line(draw, group) -> str:
    if draw(st.integers(0, 9)) == 0:
        tag = draw(st.sampled_from(KNOWN_TAGS + JUNK_TAGS))
    else:
        tag = draw(st.sampled_from(group))
    n_id, n_float, n_info = LAYOUT.get(tag, (draw(st.integers(0, 3)), draw(st.integers(0, 8)), 0))
    toks = [str(draw(st.integers(-1, 6))) for _ in range(n_id)]
    toks += [draw(small_float) for _ in range(n_float)]
    if tag.startswith("VERTEX_SE3") or tag.startswith("EDGE_SE3"):
        toks[-4:] = draw(st.sampled_from([["0", "0", "0", "1"], ["0.5", "0.5", "0.5", "0.5"]]))
    if n_info:
        d = 3 if n_info == 6 else 6
        which = draw(st.sampled_from(["identity", "toro", "ambiguous", "random"]))
        if which == "identity" or (which != "random" and d == 6):
            toks += _upper(d, draw(st.sampled_from(["1", "100", "1e-300", "1e300"])))
        elif which == "toro":
            toks += ["100", "0", "100", "400", "0", "0"]
        elif which == "ambiguous":
            toks += AMBIGUOUS
        else:
            toks += [draw(small_float) for _ in range(n_info)]
    if tag == "EDGE3" and draw(st.booleans()):
        toks = toks[:8]
    # corrupt: replace, drop or add tokens now and then
    n_mut = draw(st.integers(0, 3))
    for _ in range(n_mut):
        op = draw(st.integers(0, 2))
        k = draw(st.integers(0, len(toks)))
        if op == 0 and toks:
            toks[k % len(toks)] = draw(junk_token)
        elif op == 1 and toks:
            del toks[k % len(toks)]
        else:
            toks.insert(k, draw(junk_token))
    if draw(st.integers(0, 19)) == 0:
        return draw(st.sampled_from(["# rbench:outlier", "# comment", "", "   \t"]))
    return " ".join([tag] + toks)


@st.composite
def grammar_file(draw) -> str:
    group = draw(st.sampled_from(GROUPS))
    lines = draw(st.lists(plausible_line(group), max_size=12))
    sep = draw(st.sampled_from(["\n", "\r\n", "\r"]))
    return sep.join(lines) + draw(st.sampled_from(["", sep]))


read_options = st.fixed_dictionaries({}, optional={
    "skip_unknown": st.booleans(),
    "toro_dialect": st.sampled_from([None, "toro", "isam"]),
    "equiv": st.sampled_from(["ignore", "error"]),
    "indefinite": st.sampled_from(["error", "block-diagonal"]),
})


def _parse_or_format_error(data, name="fuzz.g2o", **kw):
    """Parse; any exception but FormatError fails the test (pytest shows it)."""
    try:
        g = loads(data, name=name, **kw)
    except FormatError as e:
        assert e.path == name
        text = data.decode("utf-8", "replace") if isinstance(data, bytes) else data
        assert e.line is None or 1 <= e.line <= len(split_lines(text)), e
        assert e.message and str(e).startswith(name)
        return e
    assert isinstance(g, PoseGraph)
    return g


GRAMMAR_REGRESSIONS = [
    # chaining 1e308 + 1e308 gave inf poses -> DatasetError from PoseGraph
    "EDGE_SE2 0 1 1e308 0 0 1 0 0 1 0 1\nEDGE_SE2 1 2 1e308 0 0 1 0 0 1 0 1",
    # entries above max/2 overflowed while symmetrizing -> LinAlgError from eigvalsh
    "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 0 0 0\nEDGE_SE2 0 1 1 0 0 1e308 0 0 1e308 0 1e308",
    "EDGE2 0 1 1 0 0 1.7e308 0 1 1 0 0",
    # subnormal g2o SE(3) information underflowed to 0 -> DatasetError from PoseGraph
    "EDGE_SE3:QUAT 0 1 0 0 0 0 0 0 1 " + " ".join(_upper(6, "5e-324")),
]


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(text=grammar_file(), opts=read_options)
@example(text=GRAMMAR_REGRESSIONS[0], opts={})
@example(text=GRAMMAR_REGRESSIONS[1], opts={})
@example(text=GRAMMAR_REGRESSIONS[2], opts={})
@example(text=GRAMMAR_REGRESSIONS[3], opts={})
@example(text="EDGE2 0 1 1 0 0 " + " ".join(AMBIGUOUS), opts={})
def test_fuzz_grammar_only_format_error(text, opts):
    _parse_or_format_error(text, **opts)


@pytest.mark.parametrize("text", GRAMMAR_REGRESSIONS)
def test_fuzz_regressions_raise_format_error(text):
    assert isinstance(_parse_or_format_error(text), FormatError)


# ---------------------------------------------------------------------------- mutation
def _chain_graph(dim: int, n: int = 6) -> PoseGraph:
    rng = np.random.default_rng(dim)
    d = lie.tangent_size(dim)
    steps = np.zeros((n - 1, d))
    steps[:, 0] = 1.0
    steps[:, dim:] = rng.normal(0, 0.3, (n - 1, d - dim))
    poses = [lie.identity(dim)]
    for s in steps:
        poses.append(lie.compose(dim, poses[-1], lie.exp(dim, s)))
    poses = np.array(poses)
    ei = np.r_[np.arange(n - 1), 0, 1]
    ej = np.r_[np.arange(1, n), n - 1, 4]
    meas = lie.between(dim, poses[ei], poses[ej])
    info = np.tile(np.diag(np.r_[np.full(dim, 100.0), np.full(d - dim, 400.0)]),
                   (ei.size, 1, 1))
    out = np.zeros(ei.size, bool)
    out[-1] = True
    return PoseGraph.build(dim, np.arange(10, 10 + n), poses, ei, ej, meas, info,
                           is_outlier=out, fixed=np.array([0]))


BASES = {f"{fmt}{dim}": dumps(_chain_graph(dim), fmt).encode()
         for fmt in ("g2o", "toro") for dim in (2, 3)}
INSERTS = (b"\x00", b"\xff", b"\xc3", b"\xe2\x82", "é".encode(), b"\n", b"\r", b"#", b" ",
           b"\xef\xbb\xbf", b"nan", b"-", b"1e999", b"\x0c", "\u2028".encode())

mutation = st.one_of(
    st.tuples(st.just("delete"), st.integers(0, 10**5)),
    st.tuples(st.just("dup_line"), st.integers(0, 10**5)),
    st.tuples(st.just("swap"), st.integers(0, 10**5), st.integers(0, 10**5)),
    st.tuples(st.just("replace"), st.integers(0, 10**5), junk_token),
    st.tuples(st.just("truncate"), st.integers(0, 10**5)),
    st.tuples(st.just("insert"), st.integers(0, 10**5),
              st.one_of(st.sampled_from(INSERTS), st.binary(min_size=1, max_size=4))),
)


def mutate(data: bytes, ops) -> bytes:
    for op in ops:
        kind, pos = op[0], op[1]
        if kind == "delete" and data:
            k = pos % len(data)
            data = data[:k] + data[k + 1:]
        elif kind == "dup_line":
            lines = data.split(b"\n")
            k = pos % len(lines)
            lines.insert(k, lines[k])
            data = b"\n".join(lines)
        elif kind in ("swap", "replace"):
            toks = data.split(b" ")
            a = pos % len(toks)
            if kind == "swap":
                b = op[2] % len(toks)
                toks[a], toks[b] = toks[b], toks[a]
            else:
                toks[a] = op[2].encode("utf-8", "surrogatepass")
            data = b" ".join(toks)
        elif kind == "truncate":
            data = data[: pos % (len(data) + 1)]
        elif kind == "insert":
            k = pos % (len(data) + 1)
            data = data[:k] + op[2] + data[k:]
    return data


@settings(max_examples=400, deadline=None)
@given(base=st.sampled_from(sorted(BASES)), ops=st.lists(mutation, min_size=1, max_size=4),
       opts=read_options)
@example(base="g2o2", ops=[("insert", 0, b"\x00")], opts={})
@example(base="g2o3", ops=[("replace", 60, "5e-324")], opts={})
@example(base="toro2", ops=[("truncate", 0)], opts={})
def test_fuzz_mutations_only_format_error(base, ops, opts):
    data = mutate(BASES[base], ops)
    _parse_or_format_error(data, **opts)
    if b"\x00" not in data:
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError:
            return
        _parse_or_format_error(text, **opts)  # str input takes the same path


def test_mutation_bases_are_valid():
    for key, data in BASES.items():
        g = loads(data, name=key)
        assert g.n_poses == 6 and g.n_edges == 7 and g.n_outliers == 1
    # the mutations really break files: these must fail
    with pytest.raises(FormatError, match="binary"):
        loads(mutate(BASES["g2o2"], [("insert", 5, b"\x00")]))
    with pytest.raises(FormatError, match="duplicate vertex id"):
        loads(mutate(BASES["toro3"], [("dup_line", 1)]))


# ---------------------------------------------------------------------------- ground truth
@settings(max_examples=150, deadline=None)
@given(kind=st.sampled_from(["pose-table", "edge-table", "graph"]),
       rows=st.lists(st.lists(st.one_of(small_float, junk_token), max_size=6), max_size=5))
@example(kind="edge-table", rows=[["0", "1", "1e308", "0", "0"], ["1", "2", "1e308", "0", "0"]])
def test_fuzz_ground_truth_only_format_error(kind, rows):
    text = "\n".join(" ".join(r) for r in rows)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "gt.txt"
        path.write_bytes(text.encode("utf-8", "surrogatepass"))
        try:
            gt = load_ground_truth(path, GT_GRAPH, kind)
        except FormatError as e:
            assert e.path == str(path)
        else:
            assert gt.shape == GT_GRAPH.poses.shape and np.all(np.isfinite(gt))


GT_GRAPH = loads(text_of(base_lines(G2O2)), name=NAME)


# ============================================================================ round trip
finite = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)


@st.composite
def unit_quaternions(draw, n, away_from_gimbal_lock=False):
    qs = []
    for _ in range(n):
        q = np.array(draw(st.lists(st.floats(-1, 1), min_size=4, max_size=4)))
        assume(np.linalg.norm(q) > 0.1)
        q = lie.quat_normalize(q)
        if away_from_gimbal_lock:
            assume(abs(lie.quat_to_rotmat(q)[2, 0]) < 0.99)
        qs.append(q)
    return np.array(qs).reshape(n, 4)


@st.composite
def pose_graphs(draw, dim, away_from_gimbal_lock=False):
    n = draw(st.integers(1, 6))
    ids = sorted(draw(st.sets(st.integers(-10**6, 10**12), min_size=n, max_size=n)))
    m = draw(st.integers(0, 8)) if n >= 2 else 0
    ei = np.array(draw(st.lists(st.integers(0, n - 1), min_size=m, max_size=m)), np.int64)
    ej = np.array(draw(st.lists(st.integers(0, max(n - 2, 0)), min_size=m, max_size=m)),
                  np.int64)
    ej = ej + (ej >= ei)                      # no self loops
    p = lie.pose_size(dim)
    d = lie.tangent_size(dim)

    def poses(k):
        if dim == 2:
            return draw(hnp.arrays(np.float64, (k, 3), elements=finite))
        t = draw(hnp.arrays(np.float64, (k, 3), elements=finite))
        return np.concatenate([t, draw(unit_quaternions(k, away_from_gimbal_lock))], axis=1)

    A = draw(hnp.arrays(np.float64, (m, d, d), elements=st.floats(-10, 10)))
    lam = draw(hnp.arrays(np.float64, (m,), elements=st.floats(1e-3, 1e3)))
    info = A @ np.swapaxes(A, 1, 2) + lam[:, None, None] * np.eye(d)
    info = 0.5 * (info + np.swapaxes(info, 1, 2))   # exactly symmetric
    assume(information_problems(info).size == 0)
    out = np.array(draw(st.lists(st.booleans(), min_size=m, max_size=m)), bool)
    fixed = np.array(sorted(draw(st.sets(st.integers(0, n - 1), max_size=2))), np.int64)
    g = PoseGraph.build(dim, ids, poses(n), ei, ej, poses(m).reshape(m, p), info,
                        is_outlier=out, fixed=fixed)
    return g


def _assert_same(g: PoseGraph, h: PoseGraph, fixed=True):
    for f in ("ids", "poses", "edge_i", "edge_j", "measurements", "information", "is_outlier"):
        assert np.array_equal(getattr(g, f), getattr(h, f)), f
    assert np.array_equal(g.kind[~g.is_outlier], h.kind[~g.is_outlier])
    if fixed:
        assert np.array_equal(g.fixed, h.fixed)


@settings(max_examples=100, deadline=None)
@given(g=st.one_of(pose_graphs(2), pose_graphs(3)))
def test_round_trip_g2o_bit_exact(g):
    _assert_same(g, loads(dumps(g, "g2o"), name="rt.g2o"))


@settings(max_examples=80, deadline=None)
@given(g=pose_graphs(2))
def test_round_trip_toro_2d_bit_exact(g):
    text = dumps(g, "toro")
    _assert_same(g, loads(text, name="rt.graph", toro_dialect="toro"), fixed=False)
    # detected dialect: the same graph, or an "ambiguous" error -- never a wrong reading
    try:
        h = loads(text, name="rt.graph")
    except FormatError as e:
        assert "toro_dialect" in e.message
    else:
        _assert_same(g, h, fixed=False)


def _rotation_distance(q1, q2):
    return np.minimum(np.abs(q1 - q2).max(axis=1), np.abs(q1 + q2).max(axis=1))


@settings(max_examples=80, deadline=None)
@given(g=pose_graphs(3, away_from_gimbal_lock=True))
def test_round_trip_toro_3d_within_1e12(g):
    h = loads(dumps(g, "toro"), name="rt.graph")
    for f in ("ids", "edge_i", "edge_j", "information", "is_outlier"):
        assert np.array_equal(getattr(g, f), getattr(h, f)), f
    for f in ("poses", "measurements"):
        a, b = getattr(g, f), getattr(h, f)
        assert np.array_equal(a[:, :3], b[:, :3]), f
        if a.size:
            assert _rotation_distance(a[:, 3:], b[:, 3:]).max() <= 1e-12, f


def _toro3d_pose_round_trip_error(q) -> float:
    g = PoseGraph.build(3, [0], np.r_[0.0, 0.0, 0.0, q][None], np.zeros(0), np.zeros(0),
                        np.zeros((0, 7)), np.zeros((0, 6, 6)))
    h = loads(dumps(g, "toro"), name="rt.graph")
    return float(_rotation_distance(g.poses[:, 3:], h.poses[:, 3:]).max())


def test_round_trip_toro_3d_at_gimbal_lock():
    """Pitch exactly +-90 degrees (regression: roll and yaw were both lost)."""
    for q in ([0.3, 0.7, -0.3, 0.7], [0.3, -0.7, 0.3, 0.7], [0, 1, 0, 1]):
        assert _toro3d_pose_round_trip_error(lie.quat_normalize(np.array(q, float))) <= 1e-12


@pytest.mark.xfail(strict=True, reason="rbench.numerics.lie.rotmat_to_euler near (not at) gimbal lock: "
                   "roll and yaw come from atan2 of entries ~cos(pitch), so a pitch 1e-9 from "
                   "90 degrees round-trips through TORO 3D with ~2e-7 rotation error (lie.py, "
                   "not owned by this test file); the property test stays 8 degrees away")
def test_round_trip_toro_3d_near_gimbal_lock():
    R = lie.euler_to_rotmat(np.array(0.4), np.array(np.pi / 2 - 1e-9), np.array(-1.1))
    assert _toro3d_pose_round_trip_error(lie.rotmat_to_quat(R)) <= 1e-12


@pytest.mark.parametrize("fmt", ["g2o", "toro"])
def test_round_trip_graph_without_edges(fmt):
    """Regression: the writer could not reshape an empty edge array."""
    g = PoseGraph.build(2, [0, 5], np.zeros((2, 3)), np.zeros(0), np.zeros(0),
                        np.zeros((0, 3)), np.zeros((0, 3, 3)))
    _assert_same(g, loads(dumps(g, fmt), name="rt", toro_dialect="toro"), fixed=False)

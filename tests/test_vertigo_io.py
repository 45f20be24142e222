"""Reading Vertigo's switchable-constraint and max-mixture g2o files (rbench.graph.io.vertigo):
the same graph as the plain g2o original plus the appended false loop closures, the switch
priors and null-hypothesis scales kept per edge, and malformed lines named by file and line."""
from __future__ import annotations

import numpy as np
import pytest

from rbench.graph import instance
from rbench.numerics import lie
from rbench.errors import FormatError
from rbench.graph.io import load, loads
from rbench.graph.model import EdgeKind

# Vertigo file -> (plain original in the data folder, robust model, appended outliers)
FILES = {
    "manhattan_switchable_100": ("manhattanOlson3500", "switchable", 100),
    "manhattan_switchable_group10_500": ("manhattanOlson3500", "switchable", 500),
    "intel_maxmix_100": ("intel_vertigo", "max-mixture", 100),
    "sphere2500_switchable_100": ("sphere2500", "switchable", 100),
    "ring_switchable_local_100": ("ring", "switchable", 100),
}
FIELDS = ("edge_i", "edge_j", "measurements", "information", "kind")


@pytest.mark.parametrize("name", list(FILES))
def test_same_graph_as_the_original_plus_the_outliers(data_dir, name):
    orig_name, model, n_out = FILES[name]
    g = load(data_dir / "vertigo" / f"{name}.g2o")
    orig = load(data_dir / f"{orig_name}.g2o")
    m = orig.n_edges
    assert g.n_edges == m + n_out
    for f in ("ids", "poses", "fixed"):
        np.testing.assert_array_equal(getattr(g, f), getattr(orig, f), err_msg=f)
    for f in FIELDS:
        np.testing.assert_array_equal(getattr(g, f)[:m], getattr(orig, f), err_msg=f)
    assert np.all(g.kind[m:] == EdgeKind.LOOP)
    v = g.meta["vertigo"]
    assert v.model == model
    # the robust edges are exactly the loop closures
    np.testing.assert_array_equal(v.edges, np.flatnonzero(g.loop_mask))
    # the labels name exactly the appended edges, and they are the last robust lines
    lab = np.loadtxt(data_dir / "vertigo" / f"{name}.outliers.txt", dtype=np.int64)
    inst = instance.build(str(data_dir / "vertigo" / f"{name}.g2o"),
                          labels=str(data_dir / "vertigo" / f"{name}.outliers.txt"))
    np.testing.assert_array_equal(np.flatnonzero(inst.graph.is_outlier), np.arange(m, m + n_out))
    np.testing.assert_array_equal(np.sort(lab[:, 0]), v.lines[-n_out:])
    kept = inst.graph.meta["vertigo"]          # kept when traced to the registry dataset
    np.testing.assert_array_equal(kept.edges, v.edges)
    if model == "switchable":
        assert v.switch_ids.size == v.edges.size == np.unique(v.switch_ids).size
        np.testing.assert_array_equal(v.switch_ids, g.n_poses + np.arange(v.edges.size))
        for a in (v.switch_initial, v.switch_prior, v.switch_information):
            np.testing.assert_array_equal(a, 1.0)     # generateDataset.py's defaults
    else:
        np.testing.assert_array_equal(v.null_scale, 1e-11)


def test_sphere_outliers_are_read_in_g2o_quaternion_order(data_dir):
    """The generator writes the appended 3D outliers' quaternions w first; read, as
    Vertigo's EdgeSE3Switchable does, in g2o's qx qy qz qw order they are rotations of
    about 180 degrees (the originals' loop closures are small)."""
    g = load(data_dir / "vertigo" / "sphere2500_switchable_100.g2o")
    angle = np.linalg.norm(lie.log(3, g.measurements)[:, 3:], axis=1)
    assert np.degrees(angle[-100:]).min() > 120
    orig_loops = g.loop_mask.copy()
    orig_loops[-100:] = False
    assert np.degrees(np.median(angle[orig_loops])) < 10
    lines = (data_dir / "vertigo" / "sphere2500_switchable_100.g2o").read_text().splitlines()
    last = lines[-1].split()
    assert last[0] == "EDGE_SE3_SWITCHABLE"
    q = np.array(last[7:11], float)
    np.testing.assert_allclose(g.measurements[-1, 3:], q / np.linalg.norm(q), atol=1e-12)


def test_ring_local_outliers_sharing_an_id_pair_are_told_apart_by_line(data_dir):
    """Local outliers can repeat an id pair; the `.outliers.txt` line column picks the edge."""
    path = data_dir / "vertigo" / "ring_switchable_local_100.g2o"
    g = load(path)
    pairs = np.stack([g.ids[g.edge_i], g.ids[g.edge_j]], 1)[-100:]
    assert len({tuple(p) for p in pairs}) < 100           # some pair repeats
    inst = instance.build(str(path), labels=str(path.with_suffix(".outliers.txt")))
    assert inst.graph.n_outliers == 100 and inst.graph.is_outlier[-100:].all()


# ----------------------------------------------------------------------------- synthetic
HEAD = ("VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\nVERTEX_SE2 2 2 0 0\nVERTEX_SE2 3 3 0 0\n"
        "EDGE_SE2 0 1 1 0 0 1 0 0 1 0 1\nEDGE_SE2 1 2 1 0 0 1 0 0 1 0 1\n"
        "EDGE_SE2 2 3 1 0 0 1 0 0 1 0 1\n")
SW = ("VERTEX_SWITCH 10 0.5\nEDGE_SWITCH_PRIOR 10 1 4\n"
      "EDGE_SE2_SWITCHABLE 0 2 10 2 0 0 7 0 0 7 0 9\n")


def test_switchable_text_matches_the_plain_text():
    g = loads(HEAD + SW)
    plain = loads(HEAD + "EDGE_SE2 0 2 2 0 0 7 0 0 7 0 9\n")
    for f in FIELDS:
        np.testing.assert_array_equal(getattr(g, f), getattr(plain, f), err_msg=f)
    v = g.meta["vertigo"]
    assert (v.edges.tolist(), v.lines.tolist(), v.switch_ids.tolist()) == ([3], [10], [10])
    assert (v.switch_initial[0], v.switch_prior[0], v.switch_information[0]) == (0.5, 1.0, 4.0)


def test_switchable_edge_between_neighbours_is_a_loop_closure():
    """Vertigo makes every edge but i -> i+1 switchable; rbench keeps them loop closures."""
    g = loads(HEAD + "VERTEX_SWITCH 10 1\nEDGE_SWITCH_PRIOR 10 1 1\n"
              "EDGE_SE2_SWITCHABLE 2 1 10 -1 0 0 1 0 0 1 0 1\n")
    assert g.kind[-1] == EdgeKind.LOOP


def test_maxmix_3d():
    head = ("VERTEX_SE3:QUAT 0 0 0 0 0 0 0 1\nVERTEX_SE3:QUAT 1 1 0 0 0 0 0 1\n"
            "VERTEX_SE3:QUAT 2 2 0 0 0 0 0 1\n")
    info = " ".join("4" if r == c else "0" for r in range(6) for c in range(r, 6))
    odo = "EDGE_SE3:QUAT 0 1 1 0 0 0 0 0 1 " + info + "\nEDGE_SE3:QUAT 1 2 1 0 0 0 0 0 1 " + info + "\n"
    g = loads(head + odo + "EDGE_SE3_MAXMIX 0 2 1e-6 2 0 0 0 0 0 1 " + info + "\n")
    plain = loads(head + odo + "EDGE_SE3:QUAT 0 2 2 0 0 0 0 0 1 " + info + "\n")
    for f in FIELDS:
        np.testing.assert_array_equal(getattr(g, f), getattr(plain, f), err_msg=f)
    assert g.meta["vertigo"].null_scale.tolist() == [1e-6]


BAD = [
    # (text appended to HEAD, line named, message part)
    ("VERTEX_SWITCH 10 1\nEDGE_SWITCH_PRIOR 10 1 1\nEDGE_SE2_SWITCHABLE 0 2 10 2 0 0 7 0 0 7 0\n",
     10, "needs 12 fields"),
    ("VERTEX_SWITCH 10 1\nEDGE_SWITCH_PRIOR 10 1 1\nEDGE_SE2_SWITCHABLE 0 2 s 2 0 0 7 0 0 7 0 9\n",
     10, "switch id 's' is not an integer"),
    ("VERTEX_SWITCH 10 1\nEDGE_SWITCH_PRIOR 10 1 1\nEDGE_SE2_SWITCHABLE 0 2 10 2 x 0 7 0 0 7 0 9\n",
     10, "'x' is not a number"),
    ("VERTEX_SWITCH 10 1\nEDGE_SWITCH_PRIOR 10 1 1\nEDGE_SE2_SWITCHABLE 0 2 11 2 0 0 7 0 0 7 0 9\n",
     10, "switch 11, which has no VERTEX_SWITCH"),
    ("VERTEX_SWITCH 10 1\nEDGE_SE2_SWITCHABLE 0 2 10 2 0 0 7 0 0 7 0 9\n",
     8, "has no EDGE_SWITCH_PRIOR"),
    ("VERTEX_SWITCH 10 1\nEDGE_SWITCH_PRIOR 10 1 0\nEDGE_SE2_SWITCHABLE 0 2 10 2 0 0 7 0 0 7 0 9\n",
     9, "information 0.0 must be positive"),
    ("VERTEX_SWITCH 10 1\nEDGE_SWITCH_PRIOR 12 1 1\nEDGE_SE2_SWITCHABLE 0 2 10 2 0 0 7 0 0 7 0 9\n",
     9, "refers to switch 12"),
    ("VERTEX_SWITCH 10 1\nVERTEX_SWITCH 10 1\nEDGE_SWITCH_PRIOR 10 1 1\n"
     "EDGE_SE2_SWITCHABLE 0 2 10 2 0 0 7 0 0 7 0 9\n", 9, "duplicate switch id 10"),
    ("VERTEX_SWITCH 10 1\nEDGE_SWITCH_PRIOR 10 1 1\nEDGE_SE2_SWITCHABLE 0 2 10 2 0 0 7 0 0 7 0 9\n"
     "EDGE_SE2_SWITCHABLE 1 3 10 2 0 0 7 0 0 7 0 9\n", 11, "already serves the switchable edge on line 10"),
    ("VERTEX_SWITCH 3 1\nEDGE_SWITCH_PRIOR 3 1 1\nEDGE_SE2_SWITCHABLE 0 2 3 2 0 0 7 0 0 7 0 9\n",
     8, "VERTEX_SWITCH id 3 is also a pose id"),
    ("VERTEX_SWITCH 10 1\nVERTEX_SWITCH 11 1\nEDGE_SWITCH_PRIOR 10 1 1\nEDGE_SWITCH_PRIOR 11 1 1\n"
     "EDGE_SE2_SWITCHABLE 0 2 10 2 0 0 7 0 0 7 0 9\n", 9, "switch 11 serves no switchable edge"),
    ("VERTEX_SWITCH 10 1\nEDGE_SWITCH_PRIOR 10 1 1\n", 8, "without any switchable edge"),
    ("EDGE_SE2_MAXMIX 0 2 0 2 0 0 7 0 0 7 0 9\n", 8, "must lie in (0, 1)"),
    ("EDGE_SE2_MAXMIX 0 2 1e-11 2 0 0 7 0 0 7 0 9\nVERTEX_SWITCH 10 1\n", 9,
     "VERTEX_SWITCH in a file of max-mixture edges"),
    ("EDGE_SE2_MAXMIX 0 2 1e-11 2 0 0 7 0 0 7 0 9\nVERTEX_SWITCH 10 1\nEDGE_SWITCH_PRIOR 10 1 1\n"
     "EDGE_SE2_SWITCHABLE 1 3 10 2 0 0 7 0 0 7 0 9\n", 11, "mixes switchable and max-mixture"),
    ("EDGE_SE2_MAXMIX 0 9 1e-11 2 0 0 7 0 0 7 0 9\n", 8, "refers to vertex 9"),
    ("EDGE_SE2_MAXMIX 0 2 1e-11 2 0 0 7 0 0 7 0 -9\n", 8, "not positive definite"),
]


@pytest.mark.parametrize("tail,line,msg", BAD, ids=[b[2] for b in BAD])
def test_malformed_lines_name_file_and_line(tail, line, msg):
    with pytest.raises(FormatError) as e:
        loads(HEAD + tail, name="v.g2o")
    assert e.value.path == "v.g2o" and e.value.line == line, str(e.value)
    assert msg in e.value.message, str(e.value)

"""The same instance gives the same numbers whichever door it comes through: a registry
name with --outliers in memory, or the file `rbench inject` wrote (with its sidecar, with
only its markers), traced back to the dataset's ground truth and clean reference.  Labels
from user files; unlabelled inputs; graphs not tied to the gauge."""
import json
import shutil

import numpy as np
import pytest

from rbench import api
from rbench.graph import instance, io, registry
from rbench.run import reference
from rbench.errors import ConfigError, FormatError
from rbench.robust.methods import MethodSpec
from rbench.graph.outliers import OutlierSpec

SPEC = OutlierSpec(ratio=0.2, seed=1)
WITH_GT = [n for n, e in registry.load_registry().items() if e.ground_truth and not e.synthetic]


def _doors(name, tmp_path, sidecar=True):
    mem = instance.build(name, SPEC)
    path = tmp_path / "x.g2o"
    api.inject_to_file(name, SPEC, path)
    if not sidecar:
        (tmp_path / "x.g2o.json").unlink()
    return mem, instance.build(str(path))


def _same_instance(mem, fil):
    assert fil.graph.content_hash() == mem.graph.content_hash()   # ground truth included
    assert fil.clean.content_hash() == mem.clean.content_hash()
    assert fil.source_dataset == mem.source_dataset


@pytest.mark.shared_data
@pytest.mark.parametrize("name", WITH_GT)
def test_file_door_finds_ground_truth(name, data_dir, tmp_path):
    mem, fil = _doors(name, tmp_path)
    assert mem.graph.ground_truth is not None and fil.labels == "sidecar"
    _same_instance(mem, fil)


@pytest.mark.parametrize("name", ["manhattan2d-1k", "sphere3d-2500"])
def test_synthetic_file_door(name, tmp_path):
    mem, fil = _doors(name, tmp_path)
    _same_instance(mem, fil)


@pytest.mark.shared_data
@pytest.mark.parametrize("name", ["M3500", "sphere2500"])
def test_markers_alone_match_by_content(name, data_dir, tmp_path):
    """Without the sidecar the labelled outliers are dropped and the rest matched to the
    registry by content hash."""
    mem, fil = _doors(name, tmp_path, sidecar=False)
    assert fil.labels == "file-markers"
    _same_instance(mem, fil)


@pytest.mark.shared_data
def test_same_numbers_through_both_doors(data_dir, tmp_path, monkeypatch):
    """INTEL has no ground truth: both doors measure against the clean graph's L2
    optimum, and the records agree in every number (the issue's 0.000265 vs 9.46 m)."""
    monkeypatch.setenv("RBENCH_CACHE", str(tmp_path / "cache"))
    path = tmp_path / "i.g2o"
    api.inject_to_file("INTEL-sesync", SPEC, path)
    method = MethodSpec.parse("dcs")
    a = api.run(api.RunSpec(dataset="INTEL-sesync", outliers=SPEC, method=method)).record
    b = api.run(api.RunSpec(dataset=str(path), method=method)).record
    assert a.reference == b.reference == "clean-l2-optimum" and b.reference_ok
    assert a.graph_hash == b.graph_hash and a.clean_graph_hash == b.clean_graph_hash
    for f in ("cost", "iterations", "ate_trans_m", "ate_rot_deg", "rpe_trans_m", "precision",
              "recall", "tp", "fp", "fn"):
        assert getattr(a, f) == getattr(b, f), f
    assert a.ate_trans_m < 1e-2
    # the unlabelled file: no reference, no precision/recall -- nothing made up
    plain = tmp_path / "plain.g2o"
    plain.write_text("".join(line for line in path.read_text().splitlines(True)
                             if not line.startswith("# rbench:outlier")))
    c = api.run(api.RunSpec(dataset=str(plain), method=method)).record
    assert c.labels == "none" and c.outliers is None and c.reference == "none"
    assert c.ate_trans_m is None and c.precision is None and c.recall is None
    assert c.cost == a.cost


def test_unmodified_dataset_file_is_the_dataset(tmp_path):
    g = registry.load_dataset("manhattan2d-1k")
    path = tmp_path / "m.g2o"
    io.write(g, path)
    inst = instance.build(str(path))
    assert inst.labels == "dataset" and inst.source_dataset == "manhattan2d-1k"
    np.testing.assert_array_equal(inst.graph.ground_truth, g.ground_truth)
    # a file that matches nothing has unknown labels and no clean graph
    other = tmp_path / "o.g2o"
    io.write(g.replace(poses=g.poses + 1.0), other)
    inst = instance.build(str(other))
    assert inst.labels == "none" and inst.clean is None and inst.source_dataset is None


def test_sidecar_that_lies_is_an_error(tmp_path):
    path = tmp_path / "x.g2o"
    api.inject_to_file("manhattan2d-1k", SPEC, path)
    side = json.loads((tmp_path / "x.g2o.json").read_text())
    side["dataset"] = "synthetic:manhattan2d?n=1000&seed=3"
    (tmp_path / "x.g2o.json").write_text(json.dumps(side))
    with pytest.raises(Exception, match="differs from that dataset"):
        instance.build(str(path))


def _labelled_copy(tmp_path, text_of_labels, name="labels.txt"):
    path = tmp_path / "x.g2o"
    api.inject_to_file("synthetic:manhattan2d?n=200&seed=4", OutlierSpec(count=5, seed=2), path)
    side = json.loads((tmp_path / "x.g2o.json").read_text())
    plain = tmp_path / "plain.g2o"
    plain.write_text("".join(line for line in path.read_text().splitlines(True)
                             if not line.startswith("# rbench:outlier")))
    lab = tmp_path / name
    lab.write_text(text_of_labels(side["outliers"]))
    return plain, lab, side


@pytest.mark.parametrize("fmt", ["sidecar", "indices", "pairs", "vertigo", "json-list"])
def test_user_labels(fmt, tmp_path):
    writers = {
        "sidecar": lambda o: json.dumps({"outliers": o}),
        "indices": lambda o: "# edge index\n" + "".join(f"{k}\n" for k, _, _ in o),
        "pairs": lambda o: "".join(f"{j} {i}\n" for _, i, j in o),       # either direction
        "vertigo": lambda o: "".join(f"{100 + k} {i} {j}\n" for k, i, j in o),
        "json-list": lambda o: json.dumps([[i, j] for _, i, j in o]),
    }
    plain, lab, side = _labelled_copy(tmp_path, writers[fmt])
    inst = instance.build(str(plain), labels=str(lab))
    assert inst.labels == "user-file"
    assert inst.graph.is_outlier.nonzero()[0].tolist() == [k for k, _, _ in side["outliers"]]
    assert inst.source_dataset is None and inst.clean.n_edges == inst.graph.n_edges - 5
    r = api.run(api.RunSpec(dataset=str(plain), labels=str(lab),
                            method=MethodSpec.parse("gnc-tls"))).record
    assert r.outliers == 5 and r.recall == 1.0 and r.reference == "clean-l2-optimum"


@pytest.mark.parametrize("text, match", [
    ("99999\n", "labels.txt:1: edge 99999 does not exist"),
    (lambda o: f"{o[0][0]}\n0 150\n", "labels.txt:2: no edge joins ids 0 and 150"),
    ("x y\n", "labels.txt:1: .*integers"),
    ("[\"a\", 1]", "labels.txt: entry .*integers"),
    ("1 2\n", r"labels.txt:1: edge 1 \(ids 1-2\) is an odometry edge: only loop closures"),
    ("[0]", r"labels.txt: entry \[0\]: edge 0 \(ids 0-1\) is an odometry edge"),
])
def test_bad_labels_name_file_and_line(text, match, tmp_path):
    """One location per message (path:line, or the JSON entry), and only loop closures
    can be outliers."""
    plain, lab, _ = _labelled_copy(tmp_path, text if callable(text) else lambda o: text)
    with pytest.raises(FormatError, match=match):
        instance.build(str(plain), labels=str(lab))


def test_labels_for_a_registry_dataset_are_refused(tmp_path):
    with pytest.raises(ConfigError, match="registry dataset"):
        instance.build("manhattan2d-1k", labels=str(tmp_path / "x"))


def test_disconnected_graph_is_an_error(tmp_path):
    g = registry.load_dataset("synthetic:manhattan2d?n=200&seed=4")
    path = tmp_path / "g.g2o"
    io.write(g, path)
    lines = path.read_text().splitlines(True)
    cut = tmp_path / "cut.g2o"      # all vertices, the first 50 edges: a truncated file
    cut.write_text("".join(lines[:1 + 200 + 50]))
    with pytest.raises(ConfigError, match=r"cut.g2o: 1[45]\d of 200 poses are not connected "
                                          r"to the gauge .*without any edge \(ids"):
        instance.build(str(cut))
    inst = instance.build(str(cut), allow_disconnected=True)
    assert inst.graph.n_poses == 200
    # two chains joined by nothing, each fixed: anchored, fine
    g2 = g.replace(fixed=np.array([0, 150]))
    keep = ~((g2.edge_i < 150) & (g2.edge_j >= 150) | (g2.edge_j < 150) & (g2.edge_i >= 150))
    two = g2.replace(**{f: getattr(g2, f)[keep] for f in
                        ("edge_i", "edge_j", "measurements", "information", "kind",
                         "is_outlier")})
    instance.check_connected(two)
    with pytest.raises(ConfigError, match="a part of"):
        instance.check_connected(two.replace(fixed=np.array([0])))


def test_reference_kinds_through_run(tmp_path):
    spec = api.RunSpec(dataset="synthetic:manhattan2d?n=200&seed=4", outliers=SPEC,
                       method=MethodSpec.parse("gnc-tls"))
    gt = api.run(spec).record
    assert gt.reference == "ground-truth" and gt.reference_ok
    import dataclasses

    l2 = api.run(dataclasses.replace(spec, reference="clean-l2-optimum")).record
    assert l2.reference == "clean-l2-optimum" and l2.reference_status == "converged"
    none = api.run(dataclasses.replace(spec, reference="none")).record
    assert none.ate_trans_m is None and none.rpe_trans_m is None
    assert none.precision == gt.precision is not None
    out = api.run(spec)
    written = api.write_outputs(out, tmp_path / "o")
    user = api.run(dataclasses.replace(spec, reference=written["reference_tum"])).record
    assert user.reference == "user-file" and user.ate_trans_m == gt.ate_trans_m
    shutil.rmtree(tmp_path / "o")
    assert reference.KINDS[0] == "auto"

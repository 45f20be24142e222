"""Reference trajectories (rbench.run.reference): ground truth where the clean graph has one,
else its L2 optimum (cached by content, cross-checked against GTSAM, judged sound or not),
a user's file, or none."""
import numpy as np
import pytest

from rbench import api
from rbench.run import reference
from rbench.graph import registry
from rbench.errors import ConfigError
from rbench.graph.io import trajectory


@pytest.fixture
def no_gt():
    g = registry.load_dataset("synthetic:manhattan2d?n=200&seed=4")
    return g.replace(ground_truth=None)


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("RBENCH_CACHE", str(tmp_path))
    return tmp_path


def test_ground_truth_is_used_when_present():
    g = registry.load_dataset("manhattan2d-1k")
    poses, kind = api.reference(g)
    assert kind == "ground-truth" and poses is g.ground_truth
    r = reference.resolve("auto", g, g, "manhattan2d-1k")
    assert r.quality.ok is True and r.quality.source == "manhattan2d-1k"


def test_optimum_is_cached_by_content_and_cross_checked(no_gt, cache, monkeypatch):
    r = reference.resolve("auto", no_gt, no_gt, "x")
    q = r.quality
    assert q.kind == "clean-l2-optimum" and q.ok is True and q.status == "converged"
    assert 0 < q.iterations < reference.REFERENCE_OPTIONS.max_iterations
    # GTSAM's LM reaches the same optimum (cost within 1e-9; flat 2D optimum: 1e-4 m)
    assert abs(q.gtsam_cost_rel) < 1e-9 and q.gtsam_max_pose_diff < 1e-4
    files = list((cache / "references-v2").glob("*.npz"))
    assert [f.stem for f in files] == [no_gt.content_hash()]

    def boom(*a, **k):
        raise AssertionError("the cached reference must not be recomputed")

    monkeypatch.setattr(reference, "get_adapter", boom)
    again = reference.resolve("auto", no_gt, no_gt, "x")
    np.testing.assert_array_equal(again.poses, r.poses)
    assert again.quality == q
    other = no_gt.replace(poses=no_gt.poses + 1e-3)
    with pytest.raises(AssertionError, match="must not be recomputed"):
        reference.resolve("auto", other, other, "x")


def test_unconverged_or_disagreeing_reference_is_not_sound():
    info = {"status": "max-iterations", "iterations": 200, "gtsam_cost_rel": 0.0,
            "gtsam_max_pose_diff": 0.0}
    assert reference.quality_of(info, "clean-l2-optimum", None).ok is False
    info = {"status": "converged", "iterations": 9, "gtsam_cost_rel": -1e-3,
            "gtsam_max_pose_diff": 1e-6}
    q = reference.quality_of(info, "clean-l2-optimum", None)
    assert q.ok is False and "disagrees" in q.note
    info["gtsam_cost_rel"] = 1e-9
    assert reference.quality_of(info, "clean-l2-optimum", None).ok is True


@pytest.mark.shared_data
def test_intel_carlone_reference_is_flagged(data_dir):
    """INTEL-carlone starts from chained odometry: NumPy LM hits its iteration cap and
    GTSAM's LM stops far away, so the clean optimum is not a sound reference."""
    g = registry.load_dataset("INTEL-carlone")
    q = reference.resolve("auto", g, g, "INTEL-carlone").quality
    assert q.ok is False and q.status == "max-iterations", q


def test_kinds_and_errors(no_gt):
    assert reference.resolve("none", no_gt, no_gt, None).poses is None
    assert reference.resolve("auto", no_gt, None, None).quality.kind == "none"
    with pytest.raises(ConfigError, match="no ground truth"):
        reference.resolve("ground-truth", no_gt, no_gt, None)
    with pytest.raises(ConfigError, match="outlier-free graph .* is unknown"):
        reference.resolve("clean-l2-optimum", no_gt, None, None)
    r = reference.resolve("l2-optimum-of-input", no_gt, None, None)
    assert r.quality.kind == "l2-optimum-of-input" and r.poses.shape == no_gt.poses.shape
    with pytest.raises(ConfigError, match="no such file"):
        reference.resolve("nonexistent.tum", no_gt, None, None)


@pytest.mark.parametrize("name", ["manhattan2d-1k", "synthetic:sphere3d?rings=6&per_ring=8"])
def test_user_reference_files_round_trip(name, tmp_path):
    """A TUM file with vertex-id timestamps (what `rbench run -o` writes) and a g2o file's
    vertices read back to the same poses."""
    g = registry.load_dataset(name)
    gt = g.ground_truth
    tum = tmp_path / "ref.tum"
    trajectory.write_tum(tum, g.dim, gt, g.ids)
    r = reference.resolve(str(tum), g, None, None)
    assert r.quality.kind == "user-file" and r.quality.source == str(tum)
    np.testing.assert_allclose(r.poses, gt, atol=1e-12)
    from rbench.graph import io

    g2o = tmp_path / "ref.g2o"
    io.write(g.replace(poses=gt), g2o)
    np.testing.assert_allclose(reference.resolve(str(g2o), g, None, None).poses, gt, atol=1e-12)


def test_tum_reference_must_match_the_graph(tmp_path):
    g = registry.load_dataset("manhattan2d-1k")
    tum = tmp_path / "short.tum"
    trajectory.write_tum(tum, 2, g.ground_truth[:10], g.ids[:10])
    with pytest.raises(Exception, match="no ground truth for 990"):
        reference.resolve(str(tum), g, None, None)
    tilted = tmp_path / "tilted.tum"
    tilted.write_text("0 0 0 0.5 0 0 0 1\n")
    with pytest.raises(Exception, match="tilted.tum:1: not a planar pose"):
        reference.resolve(str(tilted), g, None, None)

"""The reference trajectory: ground truth where it exists, else the clean L2 optimum,
computed once per graph content, cross-checked against GTSAM and cached."""
import numpy as np
import pytest

from rbench import api, registry


@pytest.fixture
def no_gt():
    g = registry.load_dataset("synthetic:manhattan2d?n=200&seed=4")
    return g.replace(ground_truth=None)


def test_ground_truth_is_used_when_present():
    g = registry.load_dataset("manhattan2d-1k")
    poses, kind = api.reference(g)
    assert kind == "ground-truth" and poses is g.ground_truth


def test_optimum_is_cached_by_content_and_cross_checked(no_gt, tmp_path, monkeypatch):
    monkeypatch.setenv("RBENCH_CACHE", str(tmp_path))
    poses, kind = api.reference(no_gt)
    assert kind == "clean-l2-optimum"
    files = list((tmp_path / "references").glob("*.npz"))
    assert [f.stem for f in files] == [no_gt.content_hash()]
    with np.load(files[0]) as z:
        np.testing.assert_array_equal(z["poses"], poses)
        # GTSAM's LM reaches the same optimum (cost within 1e-9; flat 2D optimum: 1e-4 m)
        assert abs(float(z["gtsam_cost_rel"])) < 1e-9
        assert float(z["gtsam_max_pose_diff"]) < 1e-4

    def boom(*a, **k):
        raise AssertionError("the cached reference must not be recomputed")

    monkeypatch.setattr(api, "get_adapter", boom)
    again, _ = api.reference(no_gt)
    np.testing.assert_array_equal(again, poses)
    # a different graph is a different cache entry
    other = no_gt.replace(poses=no_gt.poses + 1e-3)
    with pytest.raises(AssertionError, match="must not be recomputed"):
        api.reference(other)

"""Metrics: alignment recovers a known rigid transform, ATE/RPE of exact data are 0 and of
known perturbations as constructed, detection counts."""
import numpy as np
import pytest

from rbench.numerics import lie
from rbench.graph import metrics

RNG = np.random.default_rng(3)


def traj(dim, n=200):
    steps = lie.exp(dim, RNG.normal(scale=[0.5] * dim + [0.1] * (lie.tangent_size(dim) - dim),
                                    size=(n - 1, lie.tangent_size(dim))))
    from rbench.graph.spanning_tree import chain_odometry
    return chain_odometry(dim, lie.identity(dim), steps)


@pytest.mark.parametrize("dim", [2, 3])
def test_alignment_undoes_a_rigid_transform(dim):
    ref = traj(dim)
    A = lie.exp(dim, RNG.normal(size=lie.tangent_size(dim)) * 2)
    est = lie.compose(dim, np.broadcast_to(lie.inverse(dim, A), ref.shape), ref)
    got = metrics.align(dim, est, ref)
    np.testing.assert_allclose(lie.to_matrix(dim, got), lie.to_matrix(dim, A), atol=1e-9)
    e = metrics.ate(dim, est, ref)
    assert e.trans_rmse_m < 1e-9 and e.rot_rmse_deg < 1e-6
    assert metrics.ate(dim, est, ref, aligned=False).trans_rmse_m > 0.1
    assert metrics.rpe(dim, est, ref).trans_rmse_m < 1e-9     # RPE is frame-invariant


def test_ate_of_a_known_offset():
    ref = traj(2)
    est = ref.copy()
    est[::2, 0] += 0.3                 # alternate poses shifted: the mean shift aligns away
    e = metrics.ate(2, est, ref)
    assert abs(e.trans_rmse_m - 0.15) < 0.01 and e.rot_rmse_deg < 0.05


def test_detection_counts():
    truth = np.array([1, 1, 0, 0, 0, 1], bool)
    w = np.array([0.1, 0.9, 0.2, 1.0, 1.0, 0.0])
    d = metrics.detection(truth, w)
    assert (d.tp, d.fp, d.fn, d.tn) == (2, 1, 1, 2)
    assert d.precision == pytest.approx(2 / 3) and d.recall == pytest.approx(2 / 3)
    # 0/0 is undefined: null, never 0 or 1
    none = metrics.detection(np.zeros(3, bool), np.ones(3))
    assert none.precision is None and none.recall is None and none.f1 is None
    missed = metrics.detection(np.array([True, False]), np.ones(2))
    assert missed.precision is None and missed.recall == 0.0 and missed.f1 == 0.0
    wrong = metrics.detection(np.zeros(2, bool), np.zeros(2))
    assert wrong.precision == 0.0 and wrong.recall is None and wrong.f1 == 0.0

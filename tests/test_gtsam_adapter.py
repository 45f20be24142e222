"""``--adapter gtsam`` against the NumPy reference on the same corrupted instance.

Both minimise the same objective (same residual Log(Z^-1 Xi^-1 Xj), same information,
same canonical kernel through the mapping layer), so at a tight tolerance they reach the
same optimum: cost within 1e-10 relative (measured 2e-13 .. 3e-12 on manhattan2d-1k at
20 % outliers); poses within 1e-4, because this synthetic 2D optimum is flat (the cost
changes by < 1e-12 relative over 2e-5 m; the same effect bounds GTSAM LM vs GN, see
test_numpy_vs_gtsam.py); weights within 1e-4 accordingly.
"""
import numpy as np
import pytest

from rbench.graph import registry
from rbench.solve.interface import SolveOptions, Status, get_adapter
from rbench.robust.methods import MethodSpec
from rbench.graph.outliers import OutlierSpec, inject

TIGHT = SolveOptions(rel_cost_tol=1e-12, max_iterations=300)


@pytest.fixture(scope="module")
def corrupted():
    return inject(registry.load_dataset("manhattan2d-1k"), OutlierSpec(ratio=0.2, seed=1))


@pytest.mark.parametrize("name", ["huber", "cauchy", "tukey", "dcs"])
def test_irls_matches_numpy(corrupted, name):
    m = MethodSpec.parse(name)
    ours = get_adapter("numpy").solve(corrupted, m, TIGHT)
    lib = get_adapter("gtsam").solve(corrupted, m, TIGHT)
    assert lib.status is Status.CONVERGED
    assert abs(lib.cost - ours.cost) <= 1e-10 * ours.cost
    assert np.max(np.abs(lib.poses - ours.poses)) < 1e-4
    assert np.max(np.abs(lib.weights - ours.weights)) < 1e-4
    assert lib.extra["library_call"].startswith("gtsam.noiseModel.mEstimator.")


def test_gnc_is_gtsams_schedule_and_matches_numpy_gtsam_schedule(corrupted):
    m = MethodSpec.parse("gnc-tls", gnc_schedule="gtsam")
    lib = get_adapter("gtsam").solve(corrupted, m, SolveOptions())
    ours = get_adapter("numpy").solve(corrupted, m, SolveOptions())
    assert lib.status is Status.CONVERGED and lib.extra["gnc_schedule"] == "gtsam"
    np.testing.assert_array_equal(lib.weights > 0.5, ours.weights > 0.5)
    assert np.max(np.abs(lib.poses - ours.poses)) < 1e-4
    assert "setInlierCostThresholds" in lib.extra["library_call"]
    # the threshold GTSAM was given is c̄²/2 for the edge dimension (χ² 0.99, dof 3)
    assert lib.extra["barc_sq"] == pytest.approx(0.5 * 3.368214 ** 2, rel=1e-6)


def test_gnc_step_and_outer_cap_reach_gtsam(corrupted):
    m = MethodSpec.parse("gnc-tls", gnc_max_outer=2, gnc_step=2.0)
    r = get_adapter("gtsam").solve(corrupted, m, SolveOptions())
    assert r.iterations == 2 and r.status is Status.MAX_ITERATIONS


def test_robustify_all_puts_the_kernel_on_odometry_too(corrupted):
    m = MethodSpec.parse("huber", robustify="all")
    r = get_adapter("gtsam").solve(corrupted, m, SolveOptions())
    assert np.any(r.weights[corrupted.odometry_mask] < 1.0)

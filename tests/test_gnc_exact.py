"""The NumPy engine's ``gtsam`` GNC schedule is GTSAM's ``GncLMOptimizer`` (issue 15).

``rbench.robust.gnc.run_gtsam`` follows ``GncOptimizer::optimize`` and its inner solves are GTSAM's
LM step for step (``adapters/numpy_irls/gtsam_lm.py``), so on the same instance the two
must take the same path: the same number of GNC outer iterations, the same final weights
and poses equal within the inner LM's stopping tolerance.  That tolerance: the inner solves
stop at ``relativeErrorTol`` = 1e-6 of the cost, where the optimum is flat, and the two
engines' linear algebra differs in rounding (CHOLMOD / SciPy against GTSAM's multifrontal
Cholesky, a fixed vertex against a prior of sigma 1e-8), so the last accepted steps differ
at that level; measured at most 2.2e-6 (m or rad) on 40 such instances, asserted 1e-5.
For the same reason an inner solve's last trial step, at a relative cost change of ~1e-10
(far below ``relativeErrorTol``), can be accepted by one and rejected by the other, so the
total inner iteration counts may differ by a few (measured: 4 on one instance of 14); the
outer iterations and weights do not.

The 3D instances stay at 10-20 % outliers: on this 50-pose sphere from 25 % on both
GTSAM and the engine reject every loop closure in the first outer iteration (the
least-squares residuals are so large that mu0 is clamped to 1e-6 and every weight is
already binary), which agrees but tests nothing.
"""
import numpy as np
import pytest

gtsam = pytest.importorskip("gtsam")

from adapters.gtsam_backend.solve import solve_least_squares  # noqa: E402
from adapters.numpy_irls import gtsam_lm  # noqa: E402
from adapters.numpy_irls.adapter import _fixed_weigh  # noqa: E402
from adapters.numpy_irls.solver import Problem  # noqa: E402
from rbench.robust import gnc  # noqa: E402
from rbench.solve.interface import SolveOptions, Status, get_adapter  # noqa: E402
from rbench.graph.generators import generate  # noqa: E402
from rbench.robust.mapping import GTSAM_LM  # noqa: E402
from rbench.robust.methods import MethodSpec  # noqa: E402
from rbench.graph.outliers import OutlierSpec, inject  # noqa: E402

POSE_TOL = 1e-5


def instance(dim: int, seed: int, ratio: float):
    g = (generate("manhattan2d", n_poses=100, seed=seed) if dim == 2
         else generate("sphere3d", n_rings=5, poses_per_ring=10, seed=seed))
    return inject(g, OutlierSpec(ratio=ratio, seed=seed))


def test_parameters_are_gtsams_defaults():
    """rbench.robust.mapping.GTSAM_LM and gnc's tolerances are what a fresh GTSAM object holds."""
    p = gtsam.LevenbergMarquardtParams()
    assert (p.getlambdaInitial(), p.getlambdaFactor(), p.getlambdaUpperBound(),
            p.getlambdaLowerBound()) == (GTSAM_LM.lambda_initial, GTSAM_LM.lambda_factor,
                                         GTSAM_LM.lambda_upper_bound,
                                         GTSAM_LM.lambda_lower_bound)
    assert not p.getDiagonalDamping() and p.getUseFixedLambdaFactor()
    g = gtsam.GncLMParams(p)
    assert g.relativeCostTol == gnc.COST_TOL and g.weightsTol == gnc.GNC_WEIGHTS_TOL
    assert g.scheduler == gtsam.GncScheduler.Linear


@pytest.mark.parametrize("dim", [2, 3])
def test_lm_takes_gtsams_steps(dim):
    """Least squares on a corrupted graph (many iterations, rejected trials): the same
    accepted-step count, the same lambda after every iteration, the same final cost."""
    g = instance(dim, 0, 0.2)
    opts = SolveOptions()
    ref = solve_least_squares(g, opts)
    prob = Problem.from_graph(g)
    ours = gtsam_lm.least_squares(prob, g.poses, _fixed_weigh(np.ones(g.n_edges)), opts)
    assert ours.status is ref.status is Status.CONVERGED
    assert ours.iterations == ref.iterations > 3
    np.testing.assert_allclose([r.damping for r in ours.log],
                               [r.damping for r in ref.log[1:]], rtol=1e-12)
    assert ours.cost == pytest.approx(ref.extra["rbench_cost"], rel=1e-9)


CASES = [(2, s, 0.2 if s % 2 else 0.5) for s in range(10)] + \
        [(3, s, 0.2 if s % 2 else 0.1) for s in range(4)]


@pytest.mark.parametrize("dim,seed,ratio", CASES)
def test_gnc_tls_gtsam_schedule_is_gnclmoptimizer(dim, seed, ratio):
    g = instance(dim, seed, ratio)
    m = MethodSpec.parse("gnc-tls", gnc_schedule="gtsam")
    ours = get_adapter("numpy").solve(g, m, SolveOptions())
    ref = get_adapter("gtsam").solve(g, m, SolveOptions())
    assert ours.status is ref.status is Status.CONVERGED
    assert ours.extra["gnc_outer_iterations"] == ref.iterations
    # measured: equal but on one instance (4 apart); the engine's own LM (Marquardt
    # damping) is 6-99 apart on three of the four 3D instances
    assert abs(ours.iterations - ref.extra["inner_iterations"]) <= 5
    np.testing.assert_array_equal(ours.weights > 0.5, ref.weights > 0.5)
    np.testing.assert_allclose(ours.weights, ref.weights, atol=1e-6)
    assert np.max(np.abs(ours.poses - ref.poses)) < POSE_TOL
    # both record the first (least-squares) solve alike: what crosscheck's "first-solve"
    # flag compares (rbench.graph.crosscheck.flag)
    a, b = ours.extra, ref.extra
    assert a["gnc_first_iterations"] == b["gnc_first_iterations"] > 0
    assert a["gnc_first_cost"] == pytest.approx(b["gnc_first_cost"], rel=1e-8)


@pytest.mark.parametrize("dim,ratio", [(2, 0.5), (3, 0.1)])
def test_gnc_gm_gtsam_schedule_is_gnclmoptimizer(dim, ratio):
    g = instance(dim, 1, ratio)
    m = MethodSpec.parse("gnc-gm", gnc_schedule="gtsam")
    ours = get_adapter("numpy").solve(g, m, SolveOptions())
    ref = get_adapter("gtsam").solve(g, m, SolveOptions())
    assert ours.extra["gnc_outer_iterations"] == ref.iterations
    np.testing.assert_allclose(ours.weights, ref.weights, atol=1e-5)
    assert np.max(np.abs(ours.poses - ref.poses)) < POSE_TOL


def test_initial_mu_is_gtsams():
    """Every edge counts (GTSAM loops over all factors, known inliers too); GM's mu0 is
    not clamped to 1; TLS with nothing above cbar2/2 is GTSAM's -1 (no GNC)."""
    x2 = np.array([0.1, 50.0, 3.0])
    cbar2 = 4.0
    assert gnc.gtsam_initial_mu("tls", x2, cbar2) == pytest.approx(4.0 / 96.0)
    assert gnc.gtsam_initial_mu("tls", x2[[0]], cbar2) == -1.0
    assert gnc.gtsam_initial_mu("tls", np.array([1e9]), cbar2) == gnc.MU_MIN
    assert gnc.gtsam_initial_mu("gm", np.array([0.5]), cbar2) == pytest.approx(0.25)


def test_cost_test_compares_with_the_least_squares_cost():
    """GTSAM's first cost test is against the least-squares cost, before the weights test:
    an outer iteration whose weighted cost equals the least-squares cost ends GNC at once,
    with weights still fractional (a first ``prev_cost`` of infinity would run on)."""
    start, ls, after = np.zeros((1, 3)), np.ones((1, 3)), np.full((1, 3), 2.0)
    cbar2 = 4.0
    mu0 = gnc.gtsam_initial_mu("tls", np.array([0.0, 100.0]), cbar2)
    w = float(gnc.weights("tls", np.array([100.0]), mu0, cbar2)[0])
    assert 1e-3 < w < 1 - 1e-3

    def x2(X):
        return np.array([0.0, 100.0]) if X[0, 0] == 0 else \
            np.array([2.0, 100.0]) if X[0, 0] == 1 else np.array([2.0, 100.0 / w])

    def solve(x_from, weights, cap):
        assert x_from is start or np.array_equal(x_from, start)   # GTSAM restarts from x0
        return gnc.Inner(ls if np.all(weights == 1) else after, Status.CONVERGED, 1)

    m = MethodSpec.parse("gnc-tls", gnc_schedule="gtsam")
    out = gnc.run("tls", cbar2, np.array([False, True]), start, solve, x2, m)
    assert out.outer_iterations == 1 and out.mu == mu0
    assert out.message == "GNC weighted cost converged"
    assert out.cost == pytest.approx(0.5 * (2.0 + 100.0))

"""NumPy engine in g2o's residual convention (``SolveOptions(residual="g2o")``): Jacobians
against finite differences, residual and chi2 against the g2o library itself (g2opy),
and the optimum against the log convention's and against g2o's own Levenberg-Marquardt."""
import numpy as np
import pytest

from adapters.numpy_irls import g2o_residual
from adapters.numpy_irls.adapter import NumpyAdapter
from adapters.numpy_irls.normal_equations import assemble
from adapters.numpy_irls.solver import Problem
from rbench.numerics import lie
from rbench.graph import registry
from rbench.solve.interface import SolveOptions
from rbench.graph.io.parametrization import from_tangent
from rbench.robust.methods import MethodSpec
from test_numpy_linearize import numeric as fd_jacobian


def g2o_error(dim, X, ei, ej, Z):
    """The definition, with homogeneous matrices as g2o computes it: ``E = Z^-1 Xi^-1 Xj``;
    2D ``(x, y, theta)``, 3D translation and quaternion vector part with ``qw >= 0``."""
    M = lambda p: lie.to_matrix(dim, p)  # noqa: E731
    E = np.linalg.inv(M(Z)) @ np.linalg.inv(M(X[ei])) @ M(X[ej])
    if dim == 2:
        return np.column_stack([E[:, 0, 2], E[:, 1, 2], np.arctan2(E[:, 1, 0], E[:, 0, 0])])
    return np.column_stack([E[:, :3, 3], lie.rotmat_to_quat(E[:, :3, :3])[:, :3]])


def random_poses(dim, n, rng):
    if dim == 2:
        return np.column_stack([rng.normal(size=(n, 2)) * 3, rng.uniform(-np.pi, np.pi, n)])
    # raw quaternions of either sign (qw < 0 half the time): lie normalizes on use
    return np.column_stack([rng.normal(size=(n, 3)) * 3, rng.normal(size=(n, 4))])


def problem(dim, angles, rng):
    """Edges whose error transform E has the given rotation angles (random axes, random
    translations): ``Z = T E^-1``."""
    m = len(angles)
    X = random_poses(dim, 2 * m, rng)
    ei, ej = np.arange(m), np.arange(m, 2 * m)
    angles = np.asarray(angles, float)
    if dim == 2:
        xi = np.column_stack([rng.normal(size=(m, 2)), angles])
    else:
        axis = rng.normal(size=(m, 3))
        axis /= np.linalg.norm(axis, axis=1, keepdims=True)
        xi = np.column_stack([rng.normal(size=(m, 3)), angles[:, None] * axis])
    E = lie.exp(dim, xi)
    Z = lie.compose(dim, lie.between(dim, X[ei], X[ej]), lie.inverse(dim, E))
    if dim == 3:
        Z[::2, 3:] *= -1.0                        # same rotations, other quaternion sign
    return X, ei, ej, Z


def numeric(dim, X, ei, ej, Z, k, end):
    """Central differences of g2o's error under ``X Exp(delta)`` (error ~1e-8)."""
    return fd_jacobian(dim, X, ei, ej, Z, k, end, residual_fn=g2o_error)


# angles of E: identity, series-size, moderate, large, and within 1e-3 of pi (2D: both
# sides of the wrap; 3D: q_w = sin(5e-4), the edge of g2o's sign flip)
ANGLES = {2: [0.0, 1e-9, 0.3, -1.5, 2.9, np.pi - 1e-3, -np.pi + 1e-3],
          3: [0.0, 1e-9, 0.3, 1.5, 2.9, 3.1, np.pi - 1e-3]}


@pytest.mark.parametrize("dim", [2, 3])
def test_g2o_jacobians_match_finite_differences(dim):
    X, ei, ej, Z = problem(dim, ANGLES[dim], np.random.default_rng(3))
    r, Ji, Jj = g2o_residual.linearize(dim, X, ei, ej, Z)
    np.testing.assert_allclose(r, g2o_error(dim, X, ei, ej, Z), atol=1e-13)
    if dim == 3:                                   # the chart's sign: |q_vec| = sin(angle/2)
        np.testing.assert_allclose(np.linalg.norm(r[:, 3:], axis=1),
                                   np.sin(np.abs(ANGLES[3]) / 2), atol=1e-13)
    for k in range(ei.size):
        np.testing.assert_allclose(Ji[k], numeric(dim, X, ei, ej, Z, k, "i"), atol=2e-7)
        np.testing.assert_allclose(Jj[k], numeric(dim, X, ei, ej, Z, k, "j"), atol=2e-7)


def g2o_objects(g2o, dim):
    if dim == 2:
        return g2o.VertexSE2, g2o.EdgeSE2, lambda p: g2o.SE2(*p)
    return g2o.VertexSE3, g2o.EdgeSE3, lambda p: g2o.Isometry3d(lie.to_matrix(3, p))


@pytest.mark.parametrize("dim", [2, 3])
def test_residual_and_chi2_equal_g2os(dim):
    """g2opy's ``EdgeSE2``/``EdgeSE3`` ``compute_error``: same vector, same chi2 = r^T Omega r
    (random poses, any rotation, both quaternion signs)."""
    import g2opy as g2o  # installed by `make setup` (extra g2o); a missing one is a failure
    rng = np.random.default_rng(4)
    m, d = 200, lie.tangent_size(dim)
    X, Z = random_poses(dim, 2 * m, rng), random_poses(dim, m, rng)
    ei, ej = np.arange(m), np.arange(m, 2 * m)
    A = rng.normal(size=(m, d, d))
    info = A @ np.swapaxes(A, 1, 2) + np.eye(d)
    _, r = g2o_residual.relative_and_residuals(dim, X, ei, ej, Z)
    V, E, to = g2o_objects(g2o, dim)
    for k in range(m):
        vi, vj, e = V(), V(), E()
        vi.set_estimate(to(X[ei[k]]))
        vj.set_estimate(to(X[ej[k]]))
        e.set_vertex(0, vi)
        e.set_vertex(1, vj)
        e.set_measurement(to(Z[k]))
        e.set_information(info[k])
        e.compute_error()
        np.testing.assert_allclose(np.asarray(e.error), r[k], rtol=0, atol=1e-12)
        assert e.chi2() == pytest.approx(r[k] @ info[k] @ r[k], rel=1e-12)


GRAPHS = ["synthetic:manhattan2d?n=400&seed=1", "synthetic:sphere3d?rings=10&per_ring=20&seed=1"]
TIGHT = dict(rel_cost_tol=1e-14, step_tol=1e-12)


@pytest.fixture(scope="module", params=GRAPHS)
def solved(request):
    g = registry.load_dataset(request.param)
    return g, {res: NumpyAdapter().solve(g, MethodSpec("l2"), SolveOptions(residual=res, **TIGHT))
               for res in ("log", "g2o")}


def gradient(graph, poses, residual):
    """``g = sum J^T Omega r`` over the free poses in the given convention."""
    prob = Problem.from_graph(graph, residual=residual)
    _, T, r = prob.evaluate(poses)
    p = prob.pattern(np.ones(graph.n_edges, bool))
    return assemble(p, r, *prob.jacobians(T, r), prob.information)[1]


def test_g2o_optimum_has_zero_g2o_gradient_and_is_close_to_the_log_optimum(solved):
    """Measured: |g|inf at the g2o-mode optimum 5e-7 (2D) / 7e-8 (3D), 1e-10 / 1e-12 of its
    value at the start; at the log-mode optimum the g2o gradient is 7e-3 / 9e-2.  The optima
    differ by 3e-6 m / 8e-7 rad (2D) and 7e-5 m / 4e-6 rad (3D)."""
    g, res = solved
    gg = np.abs(gradient(g, res["g2o"].poses, "g2o")).max()
    g0 = np.abs(gradient(g, g.poses, "g2o")).max()
    gl = np.abs(gradient(g, res["log"].poses, "g2o")).max()
    assert gg < 1e-9 * g0 and gl > 1e3 * gg
    assert res["g2o"].cost <= Problem.from_graph(g, residual="g2o").x2(res["log"].poses).sum() / 2
    dx = lie.log(g.dim, lie.between(g.dim, res["log"].poses, res["g2o"].poses))
    assert 1e-8 < np.abs(dx).max() < 1e-3


def test_g2o_mode_equals_g2os_own_optimum(solved):
    """g2opy's LM (Eigen block solver, vertex 0 fixed, information Omega_g2o) from the same
    start: measured pose difference 1.7e-10 (2D) / 1.1e-10 (3D), chi2 equal to 1e-12."""
    import g2opy as g2o  # installed by `make setup` (extra g2o); a missing one is a failure
    g, res = solved
    V, E, to = g2o_objects(g2o, g.dim)
    block, linear = (g2o.BlockSolverSE2, g2o.LinearSolverEigenSE2) if g.dim == 2 else \
        (g2o.BlockSolverSE3, g2o.LinearSolverEigenSE3)
    opt = g2o.SparseOptimizer()
    opt.set_algorithm(g2o.OptimizationAlgorithmLevenberg(block(linear())))
    vs = []
    for k, p in enumerate(g.poses):
        vs.append(V())
        vs[-1].set_id(k)
        vs[-1].set_estimate(to(p))
        vs[-1].set_fixed(k == 0)
        opt.add_vertex(vs[-1])
    for k, info in enumerate(from_tangent(g.information, g.dim, "g2o")):
        e = E()
        e.set_vertex(0, vs[g.edge_i[k]])
        e.set_vertex(1, vs[g.edge_j[k]])
        e.set_measurement(to(g.measurements[k]))
        e.set_information(info)
        opt.add_edge(e)
    opt.initialize_optimization()
    opt.optimize(100)
    X = np.array([v.estimate().to_vector() for v in vs]) if g.dim == 2 else \
        lie.from_matrix(3, np.array([v.estimate().matrix() for v in vs]))
    assert np.abs(lie.log(g.dim, lie.between(g.dim, X, res["g2o"].poses))).max() < 1e-8
    assert opt.chi2() == pytest.approx(2 * res["g2o"].cost, rel=1e-10)


def test_robust_methods_run_in_g2o_mode():
    """IRLS and GNC act on g2o's x^2 (Omega_g2o); on a 2D graph with 30 % outliers GNC-TLS
    still separates them, and Gauss-Newton reaches the LM optimum."""
    from rbench.graph import metrics
    from rbench.graph.outliers import OutlierSpec, inject
    g = inject(registry.load_dataset("synthetic:manhattan2d?n=400&seed=1"),
               OutlierSpec(ratio=0.3, seed=2))
    opts = SolveOptions(residual="g2o")
    r = NumpyAdapter().solve(g, MethodSpec.parse("gnc-tls"), opts)
    d = metrics.detection(g.is_outlier, r.weights, mask=g.loop_mask)
    assert d.precision > 0.95 and d.recall > 0.95
    h = NumpyAdapter().solve(g, MethodSpec("huber"), opts)
    assert h.cost <= h.log[0].cost
    clean = registry.load_dataset("synthetic:manhattan2d?n=400&seed=1")
    lm, gn = (NumpyAdapter().solve(clean, MethodSpec("l2"),
                                   SolveOptions(residual="g2o", algorithm=a, **TIGHT))
              for a in ("lm", "gn"))
    assert gn.cost == pytest.approx(lm.cost, rel=1e-10)
    assert np.abs(lie.log(2, lie.between(2, lm.poses, gn.poses))).max() < 1e-7

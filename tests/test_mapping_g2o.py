"""The mapping layer against the installed g2o (g2opy): for every kernel that
``map_kernel(..., "g2o")`` supports, the weight g2o applies inside a real solve equals
rbench's canonical weight over x in [0, 20] (2001 points) to 1e-12
(docs/kernel-conventions.md section 3), and g2o's DCS is shown not to be the canonical one.

g2opy's ``robustify()`` is a no-op from Python (P6), so the weight is observed through one
Gauss-Newton iteration of a two-vertex SE(2) problem: vertex 0 fixed at the identity,
vertex 1 starting there, and two edges 0 -> 1

* A, no kernel, information I, measurement (0, 1, 0): error ``delta - e_y``;
* B, the kernel under test, full information Omega, measurement ``t d`` with
  ``d = (d_x, d_y, 0)``, ``d^T Omega d = 1``: error ``delta - t d``, so ``x^2 = t^2``.

With no rotation anywhere every Jacobian is the identity, and g2o's robust linearization
(H += rho' J^T Omega J, b += rho' J^T Omega e) makes the step solve
``(I + w Omega) delta = e_y + w Omega t d``, i.e. ``delta - e_y = w Omega (t d - delta)``:
w is read off the step exactly (``w = <a, b> / <b, b>``), also at x = 0, where the error of
B vanishes but its weight still enters H.  Thresholds differ from 1 so that a k-versus-k^2
mix-up (g2o's GemanMcClure takes k^2, P1) cannot pass.
"""
import numpy as np
import pytest

import g2opy as g2o  # noqa: E402  (installed by `make setup`; missing is a failure)

from rbench.robust.kernels import KERNELS  # noqa: E402
from rbench.robust.mapping import map_kernel  # noqa: E402
from kernel_cases import OMEGA, THRESHOLDS, X, kernel  # noqa: E402



def g2o_kernel(name, args):
    return getattr(g2o, name)(*args) if name else None


def g2o_weights(robust_kernel, x: np.ndarray, omega: np.ndarray = OMEGA) -> np.ndarray:
    """The weight g2o's Gauss-Newton applies to an edge whose whitened norm is x (module
    docstring), one real ``optimize(1)`` per point."""
    u = np.array([0.6, -0.8, 0.0])
    d = u / np.sqrt(u @ omega @ u)
    ey = np.array([0.0, 1.0, 0.0])
    opt = g2o.SparseOptimizer()
    opt.set_algorithm(g2o.OptimizationAlgorithmGaussNewton(
        g2o.BlockSolverSE2(g2o.LinearSolverEigenSE2())))
    v0, v1 = g2o.VertexSE2(), g2o.VertexSE2()
    for k, v in enumerate((v0, v1)):
        v.set_id(k)
        v.set_estimate(g2o.SE2(0.0, 0.0, 0.0))
        opt.add_vertex(v)
    v0.set_fixed(True)
    edge_a, edge_b = g2o.EdgeSE2(), g2o.EdgeSE2()
    for e, info in ((edge_a, np.eye(3)), (edge_b, omega)):
        e.set_vertex(0, v0)
        e.set_vertex(1, v1)
        e.set_information(info)
        opt.add_edge(e)
    edge_a.set_measurement(g2o.SE2(*ey))
    if robust_kernel is not None:
        edge_b.set_robust_kernel(robust_kernel)
    opt.initialize_optimization()
    out = np.empty_like(x)
    for n, t in enumerate(x):
        edge_b.set_measurement(g2o.SE2(*(t * d)))
        v1.set_estimate(g2o.SE2(0.0, 0.0, 0.0))
        assert opt.optimize(1) == 1
        delta = np.asarray(v1.estimate().to_vector())
        a, b = delta - ey, omega @ (t * d - delta)
        out[n] = (a @ b) / (b @ b)
    return out


SUPPORTED = [n for n in KERNELS if map_kernel(kernel(n), "g2o").supported]


def test_supported_set_is_what_g2o_has():
    assert set(SUPPORTED) == {"l2", "huber", "cauchy", "geman-mcclure", "tukey", "welsch",
                              "fair", "pseudo-huber", "tls"}
    assert map_kernel(kernel("geman-mcclure"), "g2o").args == (1.7 ** 2,)    # P1: δ = k²
    for n in set(KERNELS) - set(SUPPORTED):
        m = map_kernel(kernel(n), "g2o")
        assert m.origin == "unsupported" and m.call is None and m.note


def test_the_probe_sees_the_information_matrix():
    """Without a kernel the probe returns w = 1 at every x: it reads the weight, not Ω."""
    np.testing.assert_allclose(g2o_weights(None, X[::50]), 1.0, rtol=0, atol=1e-13)


@pytest.mark.parametrize("name", SUPPORTED)
def test_g2o_weight_equals_canonical(name):
    k = kernel(name)
    m = map_kernel(k, "g2o")
    x = X
    if name == "tls":                                   # the jump: checked separately below
        x = X[np.abs(X - k.threshold) > 1e-9]
    w = g2o_weights(g2o_kernel(m.name, m.args), x)
    np.testing.assert_allclose(w, k.weight(x), rtol=0, atol=1e-12)


def test_tls_boundary_is_inclusive_in_g2o():
    """RobustKernelSaturated(c̄): w(c̄) = 1, w(nextafter(c̄)) = 0, as canonical (P16).
    Identity information, so that g2o's chi2 is exactly t² = c̄²."""
    k = kernel("tls")
    m = map_kernel(k, "g2o")
    c = k.threshold
    x = np.array([np.nextafter(c, 0.0), c, np.nextafter(c, np.inf)])
    w = g2o_weights(g2o_kernel(m.name, m.args), x, omega=np.eye(3))
    np.testing.assert_array_equal(k.weight(x), [1.0, 1.0, 0.0])
    np.testing.assert_allclose(w, [1.0, 1.0, 0.0], rtol=0, atol=1e-12)


def test_g2o_dcs_is_not_the_canonical_dcs():
    """g2o's RobustKernelDCS(Φ) (P2, since g2o commit f0820744): ρ′ = 1 for x² ≤ Φ, but
    4Φ²(Φ − x²)/(Φ + x²)³ beyond: it jumps from 1 to 0 at x² = Φ and is negative after,
    minimal −4/27 at x² = 2Φ, where the canonical DCS weight is (2Φ/(Φ + 2Φ))² = 4/9.
    Observed in the solve (H = I + ρ′Ω stays positive definite here).  So the mapping's
    "unsupported" is justified."""
    phi = THRESHOLDS["dcs"]
    k = kernel("dcs")
    s = phi * np.array([0.0, 0.5, 1.0 - 1e-6, 1.0 + 1e-6, 2.0, 4.0, 50.0])
    x = np.sqrt(s)
    w = g2o_weights(g2o.RobustKernelDCS(phi), x)
    documented = np.where(s <= phi, 1.0, 4 * phi ** 2 * (phi - s) / (phi + s) ** 3)
    np.testing.assert_allclose(w, documented, rtol=0, atol=1e-12)
    assert w[4] == pytest.approx(-4.0 / 27.0, abs=1e-12)
    assert k.weight(x[4]) == pytest.approx(4.0 / 9.0, abs=1e-15)
    assert abs(w[3]) < 1e-6 and np.all(w[4:] < 0) and np.all(k.weight(x) > 0)
    m = map_kernel(k, "g2o")
    assert not m.supported and "negative" in m.note


def test_rbench_cannot_write_a_g2o_kernel_in_python():
    """Why g2o's missing kernels are "unsupported", not "rbench-written": g2opy's
    BaseRobustKernel has no constructor, and g2o ignores a Python subclass's robustify()
    (the subclass keeps its base class's weights)."""
    with pytest.raises(TypeError):
        type("K", (g2o.BaseRobustKernel,), {})()

    class Quarter(g2o.RobustKernelHuber):
        def robustify(self, e2, rho):
            rho[0], rho[1], rho[2] = 0.25 * e2, 0.25, 0.0

    x = np.array([0.5, 1.0, 2.0])
    np.testing.assert_allclose(g2o_weights(Quarter(1.0), x), [1.0, 1.0, 0.5],
                               rtol=0, atol=1e-12)            # Huber(1)'s, not 0.25
    assert "Python subclass" in map_kernel(kernel("arctan"), "g2o").note

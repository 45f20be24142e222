"""The mapping layer against the installed GTSAM: for every kernel GTSAM supports, the weight
GTSAM applies when it linearizes a robust factor equals rbench's canonical weight over
x in [0, 20] to 1e-12 (docs/kernel-conventions.md section 3), and GNC's cost threshold is c̄²/2.

The weight is observed where the optimizer uses it: a ``PriorFactorVector`` with a full
information matrix and ``noiseModel.Robust`` is linearized at a point whose whitened norm
is x; GTSAM scales the whitened Jacobian by sqrt(w(x)), so w = (A_robust / A_gaussian)^2.
Thresholds differ from 1 so that a k-versus-k^2 mix-up cannot pass.
"""
import gtsam
import numpy as np
import pytest

from rbench.robust.kernels import KERNELS, make_kernel
from rbench.robust.mapping import LIBRARIES, map_gnc, map_kernel, mapping_table
from kernel_cases import OMEGA, X, kernel  # noqa: E402



def gtsam_weights(mest, x: np.ndarray) -> np.ndarray:
    """Weights GTSAM's robust linearization applies at whitened norms ``x``."""
    L = np.linalg.cholesky(OMEGA)                     # Omega = L L^T
    direction = np.linalg.solve(L.T, np.array([0.6, -0.8, 0.0]))  # |L^T d| = 1
    gauss = gtsam.noiseModel.Gaussian.Information(OMEGA)
    noise = gauss if mest is None else gtsam.noiseModel.Robust.Create(mest, gauss)
    out = np.empty_like(x)
    for n, xi in enumerate(x):
        values = gtsam.Values()
        values.insert(0, np.zeros(3))
        f = gtsam.PriorFactorVector(0, -xi * direction, noise)
        f0 = gtsam.PriorFactorVector(0, -xi * direction, gauss)
        j, j0 = f.linearize(values), f0.linearize(values)   # keep alive: getA is a view
        A, A0 = np.array(j.getA()), np.array(j0.getA())
        out[n] = (A[2, 2] / A0[2, 2]) ** 2
    return out


SUPPORTED = [n for n in KERNELS if map_kernel(kernel(n), "gtsam").supported]


def test_supported_set_is_what_gtsam_has():
    assert set(SUPPORTED) == {"l2", "huber", "cauchy", "geman-mcclure", "tukey", "welsch",
                              "fair", "dcs", "tls", "l2-deadzone"}
    for n in set(KERNELS) - set(SUPPORTED):
        m = map_kernel(kernel(n), "gtsam")
        assert "no such mEstimator" in m.note and m.origin == "unsupported" and m.call is None
        assert not hasattr(gtsam.noiseModel.mEstimator, n.title().replace("-", ""))


@pytest.mark.parametrize("name", SUPPORTED)
def test_gtsam_weight_equals_canonical(name):
    k = kernel(name)
    m = map_kernel(k, "gtsam")
    mest = None if name == "l2" else getattr(gtsam.noiseModel.mEstimator, m.name)(*m.args)
    x = X
    if name == "tls":                                   # the jump: checked separately below
        x = X[np.abs(X - k.threshold) > 1e-9]
    w = gtsam_weights(mest, x)
    np.testing.assert_allclose(w, k.weight(x), rtol=0, atol=1e-12)
    if mest is not None:                                # the library's own weight() and loss()
        np.testing.assert_allclose([mest.weight(v) for v in x], k.weight(x), atol=1e-12)
        np.testing.assert_allclose([mest.loss(v) for v in x], k.cost(x), rtol=1e-12,
                                   atol=1e-12)


def test_tls_boundary_is_inclusive_in_gtsam():
    k = kernel("tls")
    mest = gtsam.noiseModel.mEstimator.TruncatedLeastSquares(*map_kernel(k, "gtsam").args)
    c = k.threshold
    assert mest.weight(c) == 1.0 == k.weight([c])[0]
    assert mest.weight(np.nextafter(c, np.inf)) == 0.0 == k.weight([np.nextafter(c, np.inf)])[0]


def test_a_k_squared_mixup_would_be_caught():
    """Guard on the test itself: GemanMcClure(k**2) is far from canonical GM(k)."""
    k = kernel("geman-mcclure")
    wrong = gtsam_weights(gtsam.noiseModel.mEstimator.GemanMcClure(k.threshold ** 2), X)
    assert np.max(np.abs(wrong - k.weight(X))) > 0.1


@pytest.mark.parametrize("loss", ["tls", "geman-mcclure"])
def test_gnc_threshold_is_half_cbar_squared(loss):
    """GncLMOptimizer takes barcSq = c̄²/2; with it, GTSAM's graduated weights (the ones
    GncOptimizer applies: GM at mu = 1/lambda, TLS GNC_LINEAR at theta = lambda/(1+lambda))
    equal rbench.robust.gnc's for the whitened norm x at every control parameter."""
    from rbench.robust import gnc

    k = make_kernel(loss, 2.7)
    g = map_gnc(k, "gtsam")
    assert g.library_threshold == pytest.approx(0.5 * 2.7 ** 2, rel=1e-15)
    graph = gtsam.NonlinearFactorGraph()
    graph.add(gtsam.PriorFactorPose2(0, gtsam.Pose2(), gtsam.noiseModel.Isotropic.Sigma(3, 1.0)))
    values = gtsam.Values()
    values.insert(0, gtsam.Pose2(0.1, 0.0, 0.0))
    params = gtsam.GncLMParams()
    params.setLossType(gtsam.GncLossType.TLS if loss == "tls" else gtsam.GncLossType.GM)
    opt = gtsam.GncLMOptimizer(graph, values, params)
    opt.setInlierCostThresholds(g.library_threshold)
    assert np.asarray(opt.getInlierCostThresholds()).ravel()[0] == g.library_threshold
    cbar = float(np.sqrt(2.0 * g.library_threshold))
    x = X[1:]
    M = gtsam.noiseModel.mEstimator
    # TLS grows lambda from small values; GM shrinks it to 1 (GTSAM clamps GM's below 1)
    for lam in ((1e-3, 0.7, 1.0, 5.0, 300.0) if loss == "tls" else (1.0, 1.3, 5.0, 300.0)):
        if loss == "tls":
            est = M.TruncatedLeastSquares(cbar, M.TruncatedLeastSquares.GradScheme.GNC_LINEAR)
            w_lib = [est.graduatedWeight(v, lam / (1.0 + lam)) for v in x]
        else:
            est = M.GemanMcClure(cbar)
            w_lib = [est.graduatedWeight(v, 1.0 / lam) for v in x]
        w = gnc.weights("tls" if loss == "tls" else "gm", x ** 2, lam, k.threshold ** 2)
        np.testing.assert_allclose(w_lib, w, rtol=0, atol=1e-12)


def test_every_library_row_exists_and_mentions_units():
    for name in KERNELS:
        rows = mapping_table(kernel(name))
        assert [r.library for r in rows] == list(LIBRARIES)
        for r in rows:
            if r.supported and r.args:
                assert r.units
            if not r.supported:
                assert r.note


def test_documented_unit_traps():
    assert map_kernel(kernel("geman-mcclure"), "g2o").args == (1.7 ** 2,)
    assert map_kernel(kernel("geman-mcclure"), "gtsam").args == (1.7,)
    assert map_kernel(kernel("arctan"), "ceres").args == (1.6 ** 2,)
    assert map_kernel(kernel("tolerant"), "ceres").args == (4.0, 0.7)
    assert map_kernel(kernel("dcs"), "gtsam").args == (2.0,)     # Phi, squared units
    dcs = map_kernel(kernel("dcs"), "g2o")
    assert not dcs.supported and "negative" in dcs.note

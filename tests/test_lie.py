"""SE(2)/SE(3) operations: round trips and agreement with GTSAM's Pose2/Pose3."""
import numpy as np
import pytest

from rbench.numerics import lie

import gtsam  # noqa: E402  (a core dependency: missing is a failure, not a skip)

RNG = np.random.default_rng(12345)


def random_se2(n, rng=RNG, scale=5.0):
    return np.column_stack([rng.uniform(-scale, scale, (n, 2)), rng.uniform(-np.pi, np.pi, n)])


def random_se3(n, rng=RNG, scale=5.0):
    q = rng.normal(size=(n, 4))
    return np.column_stack([rng.uniform(-scale, scale, (n, 3)), lie.quat_normalize(q)])


def to_gtsam2(p):
    return gtsam.Pose2(*p)


def to_gtsam3(p):
    R = lie.quat_to_rotmat(p[3:])
    return gtsam.Pose3(gtsam.Rot3(R), p[:3])


def from_gtsam3(P):
    return np.concatenate([P.translation(), lie.rotmat_to_quat(P.rotation().matrix())])


def assert_same_se3(a, b, atol=1e-12):
    """Equal as rigid transforms (q and -q are the same rotation)."""
    np.testing.assert_allclose(lie.to_matrix(3, a), lie.to_matrix(3, b), atol=atol)


def test_se2_against_gtsam():
    a, b = random_se2(50), random_se2(50)
    comp, betw, inv = lie.se2_compose(a, b), lie.se2_between(a, b), lie.se2_inverse(a)
    log = lie.se2_log(a)
    for k in range(50):
        A, B = to_gtsam2(a[k]), to_gtsam2(b[k])
        for mine, ref in ((comp[k], A.compose(B)), (betw[k], A.between(B)), (inv[k], A.inverse())):
            np.testing.assert_allclose(lie.to_matrix(2, mine), ref.matrix(), atol=1e-12)
        np.testing.assert_allclose(log[k], gtsam.Pose2.Logmap(A), atol=1e-12)
        np.testing.assert_allclose(lie.to_matrix(2, lie.se2_exp(log[k])),
                                   gtsam.Pose2.Expmap(log[k]).matrix(), atol=1e-12)


def test_se3_against_gtsam():
    a, b = random_se3(50), random_se3(50)
    comp, betw, inv = lie.se3_compose(a, b), lie.se3_between(a, b), lie.se3_inverse(a)
    log = lie.se3_log(a)
    for k in range(50):
        A, B = to_gtsam3(a[k]), to_gtsam3(b[k])
        assert_same_se3(comp[k], from_gtsam3(A.compose(B)))
        assert_same_se3(betw[k], from_gtsam3(A.between(B)))
        assert_same_se3(inv[k], from_gtsam3(A.inverse()))
        ref = gtsam.Pose3.Logmap(A)                      # GTSAM order: [omega, rho]
        np.testing.assert_allclose(log[k], np.concatenate([ref[3:], ref[:3]]), atol=1e-10)
        xi = np.concatenate([log[k][3:], log[k][:3]])
        np.testing.assert_allclose(lie.to_matrix(3, lie.se3_exp(log[k])),
                                   gtsam.Pose3.Expmap(xi).matrix(), atol=1e-10)


@pytest.mark.parametrize("scale", [1e-10, 1e-6, 1e-3, 0.5, 3.0])
def test_exp_log_round_trip(scale):
    xi2 = RNG.normal(size=(200, 3)) * scale
    xi2[:, 2] = np.clip(xi2[:, 2], -3.1, 3.1)
    np.testing.assert_allclose(lie.se2_log(lie.se2_exp(xi2)), xi2, atol=1e-12 * max(1, scale))
    xi3 = RNG.normal(size=(200, 6)) * scale
    w = xi3[:, 3:]
    th = np.linalg.norm(w, axis=1, keepdims=True)
    xi3[:, 3:] = np.where(th > 3.0, w / th * 3.0, w)
    np.testing.assert_allclose(lie.se3_log(lie.se3_exp(xi3)), xi3, atol=1e-10 * max(1, scale))


def test_group_axioms():
    for dim, gen in ((2, random_se2), (3, random_se3)):
        a, b, c = gen(100), gen(100), gen(100)
        ab_c = lie.compose(dim, lie.compose(dim, a, b), c)
        a_bc = lie.compose(dim, a, lie.compose(dim, b, c))
        np.testing.assert_allclose(lie.to_matrix(dim, ab_c), lie.to_matrix(dim, a_bc), atol=1e-11)
        e = lie.compose(dim, a, lie.inverse(dim, a))
        np.testing.assert_allclose(lie.log(dim, e), 0, atol=1e-12)
        np.testing.assert_allclose(lie.to_matrix(dim, lie.between(dim, a, b)),
                                   lie.to_matrix(dim, lie.compose(dim, lie.inverse(dim, a), b)),
                                   atol=1e-12)
        np.testing.assert_allclose(lie.to_matrix(dim, lie.from_matrix(dim, lie.to_matrix(dim, a))),
                                   lie.to_matrix(dim, a), atol=1e-12)


def test_rotation_conversions_against_gtsam():
    rpy = np.column_stack([RNG.uniform(-np.pi, np.pi, 100), RNG.uniform(-1.5, 1.5, 100),
                           RNG.uniform(-np.pi, np.pi, 100)])
    R = lie.euler_to_rotmat(rpy[:, 0], rpy[:, 1], rpy[:, 2])
    for k in range(100):
        ref = gtsam.Rot3.Ypr(rpy[k, 2], rpy[k, 1], rpy[k, 0]).matrix()
        np.testing.assert_allclose(R[k], ref, atol=1e-14)
    np.testing.assert_allclose(lie.rotmat_to_euler(R), rpy, atol=1e-12)
    # quaternion <-> matrix, including the near-180-degree cases Shepperd's method guards
    q = lie.quat_normalize(np.vstack([RNG.normal(size=(100, 4)),
                                      [[1, 0, 0, 1e-9], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]]))
    q2 = lie.rotmat_to_quat(lie.quat_to_rotmat(q))
    np.testing.assert_allclose(np.abs(np.sum(q * q2, axis=1)), 1.0, atol=1e-12)
    for k in range(20):
        ref = gtsam.Rot3.Quaternion(q[k, 3], q[k, 0], q[k, 1], q[k, 2]).matrix()
        np.testing.assert_allclose(lie.quat_to_rotmat(q[k]), ref, atol=1e-14)


def test_right_jacobian_finite_differences():
    w = RNG.normal(size=(20, 3))
    Jr = lie.so3_right_jacobian(w)
    h = 1e-6
    for k in range(20):
        num = np.empty((3, 3))
        R0 = lie.so3_exp(w[k])
        for c in range(3):
            d = np.zeros(3)
            d[c] = h
            num[:, c] = lie.so3_log(R0.T @ lie.so3_exp(w[k] + d)) / h
        np.testing.assert_allclose(Jr[k], num, atol=1e-5)


def test_unnormalized_quaternions_are_accepted():
    p = random_se3(10)
    scaled = p.copy()
    scaled[:, 3:] *= 3.7
    np.testing.assert_allclose(lie.to_matrix(3, scaled), lie.to_matrix(3, p), atol=1e-14)


@pytest.mark.parametrize("dim", [2, 3])
def test_adjoint_conjugates_exp(dim):
    """X Exp(xi) X^-1 == Exp(Ad(X) xi), and Ad is a homomorphism."""
    X = random_se2(20) if dim == 2 else random_se3(20)
    Y = random_se2(20) if dim == 2 else random_se3(20)
    xi = RNG.normal(size=(20, lie.tangent_size(dim))) * 0.3
    lhs = lie.compose(dim, lie.compose(dim, X, lie.exp(dim, xi)), lie.inverse(dim, X))
    rhs = lie.exp(dim, np.einsum("kij,kj->ki", lie.adjoint(dim, X), xi))
    np.testing.assert_allclose(lie.to_matrix(dim, lhs), lie.to_matrix(dim, rhs), atol=1e-12)
    np.testing.assert_allclose(lie.adjoint(dim, lie.compose(dim, X, Y)),
                               lie.adjoint(dim, X) @ lie.adjoint(dim, Y), atol=1e-12)


def test_cross_hat_and_normalize_are_numpys_to_the_bit():
    """The entry-by-entry hat3 / cross3 / norm3 / quat_normalize / quat_to_rotmat (faster on
    thousands of edges) give exactly what np.cross, a stacked hat and np.linalg.norm give,
    broadcasting included: the engine's iterates did not move by a bit."""
    rng = np.random.default_rng(7)
    a, b = rng.normal(size=(500, 3)), rng.normal(size=(500, 3))
    assert np.array_equal(lie.cross3(a, b), np.cross(a, b))
    assert np.array_equal(lie.cross3(a[:1], b), np.cross(a[:1], b))
    assert np.array_equal(lie.cross3(a[0], b[1]), np.cross(a[0], b[1]))
    assert np.array_equal(lie.norm3(a * 1e3), np.linalg.norm(a * 1e3, axis=-1))
    z = np.zeros(len(a))
    stacked = np.stack([np.stack([z, -a[:, 2], a[:, 1]], -1),
                        np.stack([a[:, 2], z, -a[:, 0]], -1),
                        np.stack([-a[:, 1], a[:, 0], z], -1)], -2)
    assert np.array_equal(lie.hat3(a), stacked)
    assert np.allclose((lie.hat3(a) @ b[:, :, None])[..., 0], np.cross(a, b), atol=1e-14)
    q = rng.normal(size=(500, 4)) * rng.uniform(0.1, 10.0, size=(500, 1))
    n = q / np.linalg.norm(q, axis=-1, keepdims=True)
    assert np.array_equal(lie.quat_normalize(q), np.where(n[:, 3:4] < 0, -n, n))
    x, y, zq, w = lie.quat_normalize(q).T
    R = lie.quat_to_rotmat(q)
    assert np.array_equal(R[:, 0, 1], 2 * (x * y - zq * w))
    assert np.allclose(R @ np.swapaxes(R, 1, 2), np.eye(3), atol=1e-12)

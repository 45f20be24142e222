"""The information conversions of rbench.graph.io.parametrization, checked against finite
differences of each format's own error definition."""
import numpy as np

from rbench.numerics import lie
from rbench.graph.io import parametrization as P

RNG = np.random.default_rng(7)


def isam_error(dim, z_params, xi):
    """iSAM's error vector(Z Exp(xi)) - vector(Z): translation difference in the frame of
    pose i, angle differences (wrapped)."""
    if dim == 2:
        z = z_params
        p = lie.se2_compose(z, lie.se2_exp(xi))
        e = p - z
        e[2] = lie.wrap_angle(e[2])
        return e
    R = lie.euler_to_rotmat(*z_params[3:])
    zq = np.concatenate([z_params[:3], lie.rotmat_to_quat(R)])
    p = lie.se3_compose(zq, lie.se3_exp(xi))
    rpy = lie.rotmat_to_euler(lie.quat_to_rotmat(p[3:]))
    e = np.concatenate([p[:3] - z_params[:3], lie.wrap_angle(rpy - z_params[3:])])
    return e


def numeric_jacobian(f, d, h=1e-6):
    J = np.empty((d, d))
    for c in range(d):
        dx = np.zeros(d)
        dx[c] = h
        J[:, c] = (f(dx) - f(-dx)) / (2 * h)
    return J


def test_isam_jacobian_matches_finite_differences():
    for dim, d in ((2, 3), (3, 6)):
        for _ in range(20):
            z = RNG.uniform(-1.2, 1.2, d) * np.r_[np.full(dim, 3.0), np.ones(d - dim)]
            J = P.isam_jacobian(dim, z[None])[0]
            num = numeric_jacobian(lambda xi: isam_error(dim, z, xi), d)
            np.testing.assert_allclose(J, num, atol=1e-7)


def test_euler_rate_matrix_matches_finite_differences():
    for _ in range(20):
        rpy = RNG.uniform([-3, -1.4, -3], [3, 1.4, 3])
        R0 = lie.euler_to_rotmat(*rpy)
        f = lambda w: lie.wrap_angle(lie.rotmat_to_euler(R0 @ lie.so3_exp(w)) - rpy)  # noqa: E731
        np.testing.assert_allclose(P.euler_rate_matrix(rpy[0], rpy[1]), numeric_jacobian(f, 3),
                                   atol=1e-7)


def test_g2o_se3_scale_is_the_quaternion_jacobian():
    """g2o's rotation error is the vector part of the error quaternion: d q_vec / d omega
    at zero is I/2, so information on (t, q_vec) maps to (rho, omega) by diag(1, 1/2)."""
    f = lambda xi: np.concatenate([lie.se3_exp(xi)[:3], lie.se3_exp(xi)[3:6]])  # noqa: E731
    J = numeric_jacobian(f, 6)
    np.testing.assert_allclose(J, np.diag([1, 1, 1, 0.5, 0.5, 0.5]), atol=1e-9)
    A = RNG.normal(size=(5, 6, 6))
    info = A @ np.swapaxes(A, 1, 2) + 6 * np.eye(6)
    t = P.to_tangent(info, 3, "g2o", None, np.zeros((5, 6)))
    np.testing.assert_allclose(t, np.swapaxes(J, 0, 1)[None] @ info @ J[None], atol=1e-9)
    # the inverse is exact (powers of two)
    assert np.array_equal(P.from_tangent(t, 3, "g2o"), info)


def test_square_root_information():
    S = np.triu(RNG.normal(size=(4, 3, 3))) + 3 * np.eye(3)
    vals = S[:, [0, 0, 0, 1, 1, 2], [0, 1, 2, 1, 2, 2]]
    np.testing.assert_allclose(P.sqrt_upper_to_information(vals, 3),
                               np.swapaxes(S, 1, 2) @ S, atol=1e-12)


def test_toro_order_permutation_round_trips():
    v = np.arange(6.0)[None]
    up = P.toro2d_entries_to_upper(v)
    assert up.tolist() == [[0, 1, 4, 2, 5, 3]]
    assert np.array_equal(P.upper_to_toro2d_entries(up), v)

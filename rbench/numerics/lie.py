"""Vectorized SE(2) and SE(3) operations shared by every part of rbench.

Conventions (used everywhere in rbench, see docs/conventions.md):

* A 2D pose is ``(..., 3)`` = ``[x, y, theta]``, theta in radians.
* A 3D pose is ``(..., 7)`` = ``[x, y, z, qx, qy, qz, qw]`` (g2o's order, ``quat_xyzw``).
  Quaternions need not be exactly unit: every function normalizes before use, so a
  pose read from a file is kept bit-for-bit and can be written back unchanged.
* A tangent vector is translation first, rotation second: ``[rho_x, rho_y, theta]`` in 2D
  and ``[rho_x, rho_y, rho_z, omega_x, omega_y, omega_z]`` in 3D.  (GTSAM's Pose3 puts
  rotation first; adapters permute.)
* Perturbations are on the right: ``X (+) xi = X * Exp(xi)``.  ``Exp``/``Log`` are the true
  group exponential and logarithm (translation coupled through the V matrix), i.e. the same
  maps as GTSAM's ``Pose2/Pose3.Expmap/Logmap``.

All functions broadcast over leading dimensions and contain no Python loop over poses.
"""
from __future__ import annotations

import numpy as np

_SMALL = 1e-8  # below this angle (rad) closed forms switch to Taylor series


# ----------------------------------------------------------------------------- helpers
def wrap_angle(theta: np.ndarray) -> np.ndarray:
    """Wrap angles to [-pi, pi)."""
    return (np.asarray(theta) + np.pi) % (2.0 * np.pi) - np.pi


def hat3(w: np.ndarray) -> np.ndarray:
    """Skew-symmetric matrix ``[w]x`` of ``(..., 3)`` vectors, shape ``(..., 3, 3)``.

    Written entry by entry into one array: a nested ``np.stack`` of the nine entries was
    3-4x slower on thousands of edges (BENCHMARKS.md "Clean LM against GTSAM used
    natively"); the values are the same to the bit."""
    w = np.asarray(w, dtype=float)
    out = np.zeros(w.shape[:-1] + (3, 3))
    out[..., 0, 1] = -w[..., 2]
    out[..., 0, 2] = w[..., 1]
    out[..., 1, 0] = w[..., 2]
    out[..., 1, 2] = -w[..., 0]
    out[..., 2, 0] = -w[..., 1]
    out[..., 2, 1] = w[..., 0]
    return out


def dot3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a . b`` of ``(..., 3)`` vectors, summed in order as numpy's reductions sum a 3-long
    axis (the same bits) without their machinery, slow on so short an axis."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def norm3(v: np.ndarray) -> np.ndarray:
    """``|v|`` of ``(..., 3)`` vectors: ``np.linalg.norm``'s bits (:func:`dot3`)."""
    return np.sqrt(dot3(v, v))


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a x b`` of ``(..., 3)`` vectors: ``np.cross``'s products and differences, to the
    bit, without its axis handling (2x faster on thousands of edges)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a1 * b2 - a2 * b1
    out[..., 1] = a2 * b0 - a0 * b2
    out[..., 2] = a0 * b1 - a1 * b0
    return out


def rot2(theta: np.ndarray) -> np.ndarray:
    """2x2 rotation matrices of angles ``(...,)``, shape ``(..., 2, 2)``."""
    c, s = np.cos(theta), np.sin(theta)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


# ----------------------------------------------------------------------------- quaternions
def quat_normalize(q: np.ndarray) -> np.ndarray:
    """Unit quaternions ``[qx, qy, qz, qw]`` with ``qw >= 0`` (the canonical hemisphere)."""
    q = np.asarray(q, dtype=float)
    # np.linalg.norm's bits, summed in the same order (:func:`dot3`)
    n = np.sqrt(dot3(q, q) + q[..., 3] * q[..., 3])
    q = q / n[..., None]
    return np.where(q[..., 3:4] < 0.0, -q, q)


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a * b`` of ``[qx, qy, qz, qw]`` quaternions."""
    av, aw = a[..., :3], a[..., 3:4]
    bv, bw = b[..., :3], b[..., 3:4]
    v = aw * bv + bw * av + cross3(av, bv)
    w = aw * bw - dot3(av, bv)[..., None]
    return np.concatenate([v, w], axis=-1)


def quat_conjugate(q: np.ndarray) -> np.ndarray:
    return np.concatenate([-q[..., :3], q[..., 3:4]], axis=-1)


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors ``v`` by unit quaternions ``q`` (``R(q) v``)."""
    qv, qw = q[..., :3], q[..., 3:4]
    t = 2.0 * cross3(qv, v)
    return v + qw * t + cross3(qv, t)


def quat_to_rotmat(q: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` of (not necessarily unit) quaternions ``xyzw``."""
    q = quat_normalize(q)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    out = np.empty(q.shape[:-1] + (3, 3))
    out[..., 0, 0] = 1 - 2 * (y * y + z * z)
    out[..., 0, 1] = 2 * (x * y - z * w)
    out[..., 0, 2] = 2 * (x * z + y * w)
    out[..., 1, 0] = 2 * (x * y + z * w)
    out[..., 1, 1] = 1 - 2 * (x * x + z * z)
    out[..., 1, 2] = 2 * (y * z - x * w)
    out[..., 2, 0] = 2 * (x * z - y * w)
    out[..., 2, 1] = 2 * (y * z + x * w)
    out[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return out


def rotmat_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternions ``xyzw`` (``qw >= 0``) of rotation matrices, Shepperd's method."""
    R = np.asarray(R, dtype=float)
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    tr = m00 + m11 + m22
    # four candidate formulas; pick per element the one with the largest pivot
    piv = np.stack([tr, m00, m11, m22], -1)
    k = np.argmax(piv, axis=-1)
    q = np.empty(R.shape[:-2] + (4,))
    with np.errstate(invalid="ignore", divide="ignore"):
        s0 = np.sqrt(np.maximum(1.0 + tr, 0.0)) * 2
        c0 = np.stack([(R[..., 2, 1] - R[..., 1, 2]) / s0, (R[..., 0, 2] - R[..., 2, 0]) / s0,
                       (R[..., 1, 0] - R[..., 0, 1]) / s0, 0.25 * s0], -1)
        s1 = np.sqrt(np.maximum(1.0 + m00 - m11 - m22, 0.0)) * 2
        c1 = np.stack([0.25 * s1, (R[..., 0, 1] + R[..., 1, 0]) / s1,
                       (R[..., 0, 2] + R[..., 2, 0]) / s1, (R[..., 2, 1] - R[..., 1, 2]) / s1], -1)
        s2 = np.sqrt(np.maximum(1.0 + m11 - m00 - m22, 0.0)) * 2
        c2 = np.stack([(R[..., 0, 1] + R[..., 1, 0]) / s2, 0.25 * s2,
                       (R[..., 1, 2] + R[..., 2, 1]) / s2, (R[..., 0, 2] - R[..., 2, 0]) / s2], -1)
        s3 = np.sqrt(np.maximum(1.0 + m22 - m00 - m11, 0.0)) * 2
        c3 = np.stack([(R[..., 0, 2] + R[..., 2, 0]) / s3, (R[..., 1, 2] + R[..., 2, 1]) / s3,
                       0.25 * s3, (R[..., 1, 0] - R[..., 0, 1]) / s3], -1)
    for idx, c in enumerate((c0, c1, c2, c3)):
        sel = k == idx
        q[sel] = c[sel]
    return quat_normalize(q)


def euler_to_rotmat(roll, pitch, yaw) -> np.ndarray:
    """``R = Rz(yaw) Ry(pitch) Rx(roll)``: the convention of TORO/iSAM ``VERTEX3``/``EDGE3``
    and of GTSAM's ``Rot3.Ypr(yaw, pitch, roll)``."""
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    return np.stack(
        [
            np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], -1),
            np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], -1),
            np.stack([-sp, cp * sr, cp * cr], -1),
        ],
        -2,
    )


def rotmat_to_euler(R: np.ndarray) -> np.ndarray:
    """Inverse of :func:`euler_to_rotmat`: ``(..., 3)`` = ``[roll, pitch, yaw]``,
    pitch in [-pi/2, pi/2]."""
    R = np.asarray(R, dtype=float)
    cp = np.hypot(R[..., 0, 0], R[..., 1, 0])
    pitch = np.arctan2(-R[..., 2, 0], cp)
    roll = np.arctan2(R[..., 2, 1], R[..., 2, 2])
    yaw = np.arctan2(R[..., 1, 0], R[..., 0, 0])
    # gimbal lock (pitch = +-90 deg): only yaw -+ roll is defined; report roll = 0
    lock = cp < 1e-12
    if np.any(lock):
        roll = np.where(lock, 0.0, roll)
        yaw = np.where(lock, np.arctan2(-R[..., 0, 1], R[..., 1, 1]), yaw)
    return np.stack([roll, pitch, yaw], -1)


# ----------------------------------------------------------------------------- SO(3)
def so3_exp_quat(w: np.ndarray) -> np.ndarray:
    """Unit quaternion ``xyzw`` of the rotation vector ``w`` (..., 3)."""
    w = np.asarray(w, dtype=float)
    th = norm3(w)[..., None]
    small = th < _SMALL
    th_safe = np.where(small, 1.0, th)
    k = np.where(small, 0.5 - th * th / 48.0, np.sin(0.5 * th_safe) / th_safe)
    return np.concatenate([k * w, np.cos(0.5 * th)], axis=-1)


def so3_log_quat(q: np.ndarray) -> np.ndarray:
    """Rotation vector (..., 3) of quaternions ``xyzw``, angle in [0, pi]."""
    q = quat_normalize(q)
    v, w = q[..., :3], q[..., 3:4]
    n = norm3(v)[..., None]
    small = n < _SMALL
    n_safe = np.where(small, 1.0, n)
    w_safe = np.where(small, w, 1.0)
    k = np.where(small, 2.0 / w_safe * (1.0 - n * n / (3.0 * w_safe * w_safe)),
                 2.0 * np.arctan2(n, w) / n_safe)
    return k * v


def so3_exp(w: np.ndarray) -> np.ndarray:
    """Rotation matrices of rotation vectors (Rodrigues)."""
    return quat_to_rotmat(so3_exp_quat(w))


def so3_log(R: np.ndarray) -> np.ndarray:
    """Rotation vectors of rotation matrices."""
    return so3_log_quat(rotmat_to_quat(R))


def _so3_coeffs(th: np.ndarray):
    """``A = sin t / t``, ``B = (1 - cos t)/t^2``, ``C = (t - sin t)/t^3`` with series near 0."""
    small = th < 1e-4
    t = np.where(small, 1.0, th)
    t2 = th * th
    A = np.where(small, 1 - t2 / 6 + t2 * t2 / 120, np.sin(t) / t)
    B = np.where(small, 0.5 - t2 / 24 + t2 * t2 / 720, (1 - np.cos(t)) / (t * t))
    C = np.where(small, 1 / 6 - t2 / 120 + t2 * t2 / 5040, (t - np.sin(t)) / (t * t * t))
    return A, B, C


def so3_right_jacobian(w: np.ndarray) -> np.ndarray:
    """Right Jacobian ``Jr(w)`` of SO(3): ``Exp(w + d) ~= Exp(w) Exp(Jr(w) d)``."""
    w = np.asarray(w, dtype=float)
    th = norm3(w)
    _, B, C = _so3_coeffs(th)
    W = hat3(w)
    return np.eye(3) - B[..., None, None] * W + C[..., None, None] * (W @ W)


# ----------------------------------------------------------------------------- SE(2)
def se2_compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a * b`` for 2D poses ``[x, y, theta]``; the angle is wrapped to [-pi, pi)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    x = a[..., 0] + c * b[..., 0] - s * b[..., 1]
    y = a[..., 1] + s * b[..., 0] + c * b[..., 1]
    return np.stack([x, y, wrap_angle(a[..., 2] + b[..., 2])], -1)


def se2_inverse(a: np.ndarray) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    x = -c * a[..., 0] - s * a[..., 1]
    y = s * a[..., 0] - c * a[..., 1]
    return np.stack([x, y, wrap_angle(-a[..., 2])], -1)


def se2_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a^-1 * b``: pose of b in the frame of a."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    dx, dy = b[..., 0] - a[..., 0], b[..., 1] - a[..., 1]
    return np.stack([c * dx + s * dy, -s * dx + c * dy, wrap_angle(b[..., 2] - a[..., 2])], -1)


def se2_exp(xi: np.ndarray) -> np.ndarray:
    """Group exponential of ``[rho_x, rho_y, theta]`` (GTSAM ``Pose2.Expmap``)."""
    xi = np.asarray(xi, dtype=float)
    w = xi[..., 2]
    small = np.abs(w) < _SMALL
    ws = np.where(small, 1.0, w)
    a = np.where(small, 1.0 - w * w / 6.0, np.sin(ws) / ws)          # sin w / w
    b = np.where(small, 0.5 * w, (1.0 - np.cos(ws)) / ws)            # (1 - cos w) / w
    x = a * xi[..., 0] - b * xi[..., 1]
    y = b * xi[..., 0] + a * xi[..., 1]
    return np.stack([x, y, wrap_angle(w)], -1)


def se2_log(p: np.ndarray) -> np.ndarray:
    """Group logarithm of 2D poses (GTSAM ``Pose2.Logmap``), theta wrapped to [-pi, pi)."""
    p = np.asarray(p, dtype=float)
    w = wrap_angle(p[..., 2])
    h = 0.5 * w
    small = np.abs(w) < 1e-4
    hs = np.where(small, 1.0, h)
    hc = np.where(small, 1.0 - w * w / 12.0 - w ** 4 / 720.0, hs / np.tan(hs))  # (w/2) cot(w/2)
    x = hc * p[..., 0] + h * p[..., 1]
    y = -h * p[..., 0] + hc * p[..., 1]
    return np.stack([x, y, w], -1)


# ----------------------------------------------------------------------------- SE(3)
def se3_compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a * b`` for 3D poses ``[x, y, z, qx, qy, qz, qw]`` (result unit, ``qw >= 0``)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    qa, qb = quat_normalize(a[..., 3:]), quat_normalize(b[..., 3:])
    t = a[..., :3] + quat_rotate(qa, b[..., :3])
    return np.concatenate([t, quat_normalize(quat_multiply(qa, qb))], axis=-1)


def se3_inverse(a: np.ndarray) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    qi = quat_conjugate(quat_normalize(a[..., 3:]))
    return np.concatenate([-quat_rotate(qi, a[..., :3]), quat_normalize(qi)], axis=-1)


def se3_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a^-1 * b``: pose of b in the frame of a."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    qai = quat_conjugate(quat_normalize(a[..., 3:]))
    t = quat_rotate(qai, b[..., :3] - a[..., :3])
    return np.concatenate([t, quat_normalize(quat_multiply(qai, quat_normalize(b[..., 3:])))], -1)


def se3_exp(xi: np.ndarray) -> np.ndarray:
    """Group exponential of ``[rho, omega]`` (GTSAM ``Pose3.Expmap`` with its halves swapped)."""
    xi = np.asarray(xi, dtype=float)
    rho, w = xi[..., :3], xi[..., 3:]
    th = norm3(w)
    _, B, C = _so3_coeffs(th)
    W = hat3(w)
    V = np.eye(3) + B[..., None, None] * W + C[..., None, None] * (W @ W)
    t = np.einsum("...ij,...j->...i", V, rho)
    return np.concatenate([t, so3_exp_quat(w)], axis=-1)


def se3_log(p: np.ndarray) -> np.ndarray:
    """Group logarithm ``[rho, omega]`` of 3D poses (GTSAM ``Pose3.Logmap``, halves swapped)."""
    p = np.asarray(p, dtype=float)
    w = so3_log_quat(p[..., 3:])
    th = norm3(w)
    A, B, _ = _so3_coeffs(th)
    small = th < 1e-4
    ts = np.where(small, 1.0, th)
    # V^-1 = I - W/2 + D W^2 with D = (1 - A / (2 B)) / t^2
    D = np.where(small, 1 / 12 + th * th / 720 + th ** 4 / 30240,
                 (1.0 - A / (2.0 * np.where(small, 1.0, B))) / (ts * ts))
    W = hat3(w)
    Vinv = np.eye(3) - 0.5 * W + D[..., None, None] * (W @ W)
    rho = np.einsum("...ij,...j->...i", Vinv, p[..., :3])
    return np.concatenate([rho, w], axis=-1)


# ----------------------------------------------------------------------------- by dimension
def pose_size(dim: int) -> int:
    """Length of a pose vector: 3 (2D) or 7 (3D)."""
    return {2: 3, 3: 7}[dim]


def tangent_size(dim: int) -> int:
    """Length of a tangent vector: 3 (2D) or 6 (3D)."""
    return {2: 3, 3: 6}[dim]


def compose(dim: int, a, b):
    return se2_compose(a, b) if dim == 2 else se3_compose(a, b)


def inverse(dim: int, a):
    return se2_inverse(a) if dim == 2 else se3_inverse(a)


def between(dim: int, a, b):
    return se2_between(a, b) if dim == 2 else se3_between(a, b)


def exp(dim: int, xi):
    return se2_exp(xi) if dim == 2 else se3_exp(xi)


def log(dim: int, p):
    return se2_log(p) if dim == 2 else se3_log(p)


def identity(dim: int, n: int | None = None) -> np.ndarray:
    """Identity pose(s) in the vector form of ``dim``."""
    e = np.zeros(pose_size(dim))
    if dim == 3:
        e[6] = 1.0
    return e if n is None else np.tile(e, (n, 1))


def adjoint(dim: int, p: np.ndarray) -> np.ndarray:
    """Adjoint matrices ``Ad(X)`` ``(..., d, d)`` of poses, tangent order translation first:
    ``X Exp(xi) X^-1 = Exp(Ad(X) xi)``, so a right perturbation of ``X`` is the left
    perturbation ``Ad(X) xi``.  2D: ``[[R, (t_y, -t_x)^T], [0, 1]]``; 3D:
    ``[[R, [t]x R], [0, R]]``."""
    p = np.asarray(p, dtype=float)
    R, t = rotation_matrices(dim, p), p[..., :dim]
    out = np.zeros(p.shape[:-1] + (tangent_size(dim),) * 2)
    out[..., :dim, :dim] = R
    if dim == 2:
        out[..., 0, 2], out[..., 1, 2], out[..., 2, 2] = t[..., 1], -t[..., 0], 1.0
    else:
        out[..., 3:, 3:] = R
        out[..., :3, 3:] = hat3(t) @ R
    return out


def to_matrix(dim: int, p: np.ndarray) -> np.ndarray:
    """Homogeneous matrices ``(..., dim+1, dim+1)`` of poses."""
    p = np.asarray(p, dtype=float)
    T = np.zeros(p.shape[:-1] + (dim + 1, dim + 1))
    if dim == 2:
        T[..., :2, :2] = rot2(p[..., 2])
        T[..., :2, 2] = p[..., :2]
    else:
        T[..., :3, :3] = quat_to_rotmat(p[..., 3:])
        T[..., :3, 3] = p[..., :3]
    T[..., dim, dim] = 1.0
    return T


def from_matrix(dim: int, T: np.ndarray) -> np.ndarray:
    """Inverse of :func:`to_matrix`."""
    T = np.asarray(T, dtype=float)
    if dim == 2:
        return np.stack([T[..., 0, 2], T[..., 1, 2], np.arctan2(T[..., 1, 0], T[..., 0, 0])], -1)
    return np.concatenate([T[..., :3, 3], rotmat_to_quat(T[..., :3, :3])], axis=-1)


def rotation_matrices(dim: int, p: np.ndarray) -> np.ndarray:
    """Rotation part ``(..., dim, dim)`` of poses."""
    p = np.asarray(p, dtype=float)
    return rot2(p[..., 2]) if dim == 2 else quat_to_rotmat(p[..., 3:])


def translations(dim: int, p: np.ndarray) -> np.ndarray:
    return np.asarray(p, dtype=float)[..., :dim]

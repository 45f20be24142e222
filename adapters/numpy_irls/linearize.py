"""Residuals and analytic Jacobians of all edges at once (no Python loop per edge).

Residual (rbench's convention, the same as GTSAM's BetweenFactor):
``r = Log(E)``, ``E = Z^-1 Xi^-1 Xj``.  With right perturbations ``Xi Exp(di)``,
``Xj Exp(dj)`` and ``T = Xi^-1 Xj``::

    E(d) = E Exp(-Ad(T^-1) di + dj)        =>   dr = Jr^-1(r) (-Ad(T^-1) di + dj)

so ``J_i = -Jr^-1(r) Ad(T^-1)`` and ``J_j = Jr^-1(r)``, with the exact inverse right
Jacobian of SE(2)/SE(3) (Sola et al., "A micro Lie theory", 2018; Barfoot, "State
Estimation for Robotics", eq. 7.86 for the SE(3) Q block).  Exactness matters: with an
approximate Jacobian the solver's fixed point would not be the optimum of the cost.

Tangent order is translation first, rotation second.
"""
from __future__ import annotations

import numpy as np

from rbench.numerics import lie

# ----------------------------------------------------------------------------- SE(2)


def _se2_jr_inv(r: np.ndarray) -> np.ndarray:
    """Inverse right Jacobian of SE(2) at ``r = (rho_x, rho_y, theta)``, ``(m, 3, 3)``.

    ``Jr = [[A, b], [0, 1]]`` with ``A = [[s/t, (1-c)/t], [(c-1)/t, s/t]]`` and
    ``b = [(t rx - ry + ry c - rx s)/t^2, (rx + t ry - rx c - ry s)/t^2]``, so
    ``Jr^-1 = [[A^-1, -A^-1 b], [0, 1]]``.
    """
    rx, ry, t = r[:, 0], r[:, 1], r[:, 2]
    m = r.shape[0]
    small = np.abs(t) < 1e-6
    ts = np.where(small, 1.0, t)
    s, c = np.sin(ts), np.cos(ts)
    # A^-1 = (t / (2 - 2c)) [[s, c - 1], [1 - c, s]] = [[h, -t/2], [t/2, h]], h = (t/2) cot(t/2)
    h = np.where(small, 1.0 - t * t / 12.0, 0.5 * ts * s / np.where(small, 1.0, 1.0 - c))
    half = 0.5 * t
    bx = np.where(small, -ry / 2.0 + t * rx / 6.0, (ts * rx - ry + ry * c - rx * s) / (ts * ts))
    by = np.where(small, rx / 2.0 + t * ry / 6.0, (rx + ts * ry - rx * c - ry * s) / (ts * ts))
    out = np.zeros((m, 3, 3))
    out[:, 0, 0] = h
    out[:, 0, 1] = -half
    out[:, 1, 0] = half
    out[:, 1, 1] = h
    out[:, 0, 2] = -(h * bx - half * by)
    out[:, 1, 2] = -(half * bx + h * by)
    out[:, 2, 2] = 1.0
    return out


def se2_adjoint_inv(T: np.ndarray) -> np.ndarray:
    """``Ad(T^-1)`` for 2D poses T, order (x, y, theta)."""
    c, s = np.cos(T[:, 2]), np.sin(T[:, 2])
    tx, ty = T[:, 0], T[:, 1]
    # T^-1 = (R^T, -R^T t); Ad(R, t) = [[R, (ty, -tx)^T], [0, 1]]
    ix, iy = -(c * tx + s * ty), -(-s * tx + c * ty)
    out = np.zeros((T.shape[0], 3, 3))
    out[:, 0, 0], out[:, 0, 1], out[:, 1, 0], out[:, 1, 1] = c, s, -s, c
    out[:, 0, 2], out[:, 1, 2] = iy, -ix
    out[:, 2, 2] = 1.0
    return out


# ----------------------------------------------------------------------------- SE(3)


def _outer(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[:, :, None] * b[:, None, :]


def _so3_jr_inv(w: np.ndarray) -> np.ndarray:
    """Inverse right Jacobian of SO(3): ``I + W/2 + D W^2``, ``D = (1 - (t/2)cot(t/2))/t^2``,
    with ``W^2 = w w^T - t^2 I``."""
    th2 = np.einsum("ki,ki->k", w, w)
    th = np.sqrt(th2)
    small = th < 1e-4
    ts = np.where(small, 1.0, th)
    D = np.where(small, 1 / 12 + th2 / 720 + th2 * th2 / 30240,
                 (1.0 - 0.5 * ts / np.tan(0.5 * ts)) / (ts * ts))
    out = 0.5 * lie.hat3(w) + D[:, None, None] * _outer(w, w)
    out += (1.0 - D * th2)[:, None, None] * np.eye(3)
    return out


def _se3_q(rho: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Barfoot's ``Q(rho, phi)`` block of the SE(3) left Jacobian,
    ``Q = P/2 + c1 (WP + PW + WPW) + c2 (W^2 P + P W^2 - 3 WPW) + c3 (WPW^2 + W^2 PW)``,
    evaluated without matrix products through ``[a]x[b]x = b a^T - (a.b) I``:
    ``WPW = -(w.rho) W`` and the other products reduce to outer products of w, rho and
    ``W rho``."""
    th2 = np.einsum("ki,ki->k", w, w)
    th = np.sqrt(th2)
    small = th < 0.05
    t = np.where(small, 1.0, th)
    c1 = np.where(small, 1 / 6 - th2 / 120 + th2 * th2 / 5040, (t - np.sin(t)) / t ** 3)
    c2 = np.where(small, 1 / 24 - th2 / 720 + th2 * th2 / 40320,
                  (t * t + 2 * np.cos(t) - 2) / (2 * t ** 4))
    c3 = np.where(small, 1 / 120 - th2 / 2520 + th2 * th2 / 120960,
                  (2 * t - 3 * np.sin(t) + t * np.cos(t)) / (2 * t ** 5))
    wr = np.einsum("ki,ki->k", w, rho)
    W = lie.hat3(w)
    Wr = lie.cross3(w, rho)
    c = lambda v: v[:, None, None]  # noqa: E731
    out = 0.5 * lie.hat3(rho)
    out += c(c1) * (_outer(rho, w) + _outer(w, rho) - c(wr) * W)
    out += c(c2) * (_outer(Wr, w) - _outer(w, Wr) + c(wr) * W)
    out += c(-2.0 * c3 * wr) * _outer(w, w)
    out += c(-2.0 * c1 * wr + 2.0 * c3 * wr * th2) * np.eye(3)
    return out


def _se3_jr_inv(r: np.ndarray) -> np.ndarray:
    """Inverse right Jacobian of SE(3) at ``r = (rho, omega)``: ``Jr(r) = Jl(-r)`` and
    ``Jl^-1 = [[Jl^-1, -Jl^-1 Q Jl^-1], [0, Jl^-1]]`` (order rho, omega)."""
    rho, w = r[:, :3], r[:, 3:]
    A = _so3_jr_inv(w)                       # = Jl^-1(-w)
    Q = _se3_q(-rho, -w)
    out = np.zeros((r.shape[0], 6, 6))
    out[:, :3, :3] = A
    out[:, 3:, 3:] = A
    out[:, :3, 3:] = -A @ Q @ A
    return out


def se3_adjoint_inv(T: np.ndarray) -> np.ndarray:
    """``Ad(T^-1) = [[R^T, -R^T [t]x], [0, R^T]]`` for 3D poses T (order rho, omega)."""
    R = lie.quat_to_rotmat(T[:, 3:])
    Rt = np.swapaxes(R, 1, 2)
    out = np.zeros((T.shape[0], 6, 6))
    out[:, :3, :3] = Rt
    out[:, 3:, 3:] = Rt
    out[:, :3, 3:] = -Rt @ lie.hat3(T[:, :3])
    return out


# ----------------------------------------------------------------------------- public


def relative_and_residuals(dim: int, poses: np.ndarray, edge_i, edge_j, measurements):
    """``T = Xi^-1 Xj`` and ``r = Log(Z^-1 T)`` for every edge."""
    T = lie.between(dim, poses[edge_i], poses[edge_j])
    return T, lie.log(dim, lie.between(dim, measurements, T))


def jacobians(dim: int, T: np.ndarray, r: np.ndarray):
    """``J_i, J_j`` ``(m, d, d)`` from the relative poses and residuals."""
    if dim == 2:
        Jinv, Adi = _se2_jr_inv(r), se2_adjoint_inv(T)
    else:
        Jinv, Adi = _se3_jr_inv(r), se3_adjoint_inv(T)
    return -Jinv @ Adi, Jinv


def linearize(dim: int, poses: np.ndarray, edge_i, edge_j, measurements):
    """Residuals ``(m, d)`` and Jacobians ``J_i, J_j`` ``(m, d, d)`` w.r.t. right
    perturbations of ``X_i`` and ``X_j``."""
    T, r = relative_and_residuals(dim, poses, edge_i, edge_j, measurements)
    return (r, *jacobians(dim, T, r))


def retract(dim: int, poses: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """``X Exp(delta)`` for every pose (right perturbation)."""
    return lie.compose(dim, poses, lie.exp(dim, delta))

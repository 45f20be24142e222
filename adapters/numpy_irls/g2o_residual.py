"""g2o's residual convention (``SolveOptions(residual="g2o")``): residuals and exact analytic
Jacobians of all edges at once, with the same signatures as :mod:`.linearize`.

Why: to minimise exactly the objective g2o minimises, ``sum rho(r^T Omega_g2o r)``, so that
the NumPy engine can be compared with g2o like for like.  g2o's error of an edge ``i -> j``
is a chart of the error transform ``E = Z^-1 Xi^-1 Xj`` (``EdgeSE2::computeError``:
``_inverseMeasurement * (from.inverse() * to)``; ``EdgeSE3::computeError``:
``_inverseMeasurement * from.inverse() * to``), not its log map:

* SE(2): ``r = (x, y, theta)`` of E, theta wrapped to [-pi, pi) (g2o's ``normalize_theta``).
* SE(3): ``r = (t_E, q_vec)``, the translation of E and the vector part of its unit
  quaternion taken with ``q_w >= 0`` (``internal::toVectorMQT``).

``Omega_g2o`` is the information the g2o file states, i.e.
``rbench.graph.io.parametrization.from_tangent(graph.information, dim, "g2o")``: equal to rbench's
in 2D; in 3D the rotation block is 4x (cross block 2x) because ``q_vec ~= omega / 2``.  Both
objectives agree to second order in the residual; their optima differ slightly.

Jacobians, w.r.t. the engine's right perturbations ``Xi Exp(di)``, ``Xj Exp(dj)`` (the
retraction is the log convention's): ``E(d) = E Exp(xi)`` with ``xi = -Ad(T^-1) di + dj``
and ``T = Xi^-1 Xj`` (see :mod:`.linearize`), and ``dr/dxi = D(E)`` at ``xi = 0``:

* SE(2): ``D = blockdiag(R_E, 1)``: the translation moves by ``R_E rho``, theta by ``phi``.
* SE(3): ``D = blockdiag(R_E, (q_w I + [q_vec]x) / 2)``: the translation moves by
  ``R_E rho``; ``q_E (x) (phi/2, 1)`` moves the vector part by ``(q_w phi + q_vec x phi)/2``.
  Using the *normalised* ``(q_vec, q_w)`` (``q_w >= 0``) makes the sign flip of g2o's chart
  part of the derivative.  ``q_w`` is recovered from the residual as
  ``sqrt(1 - |q_vec|^2)`` (error ~1e-16 / q_w: exact unless E's angle is within ~1e-8 of
  pi, where g2o's residual is discontinuous anyway).

So ``J_j = D`` and ``J_i = -D Ad(T^-1)``.
"""
from __future__ import annotations

import numpy as np

from rbench.numerics import lie

from .linearize import se2_adjoint_inv, se3_adjoint_inv


def relative_and_residuals(dim: int, poses: np.ndarray, edge_i, edge_j, measurements):
    """``T = Xi^-1 Xj`` and g2o's error of ``E = Z^-1 T`` for every edge."""
    T = lie.between(dim, poses[edge_i], poses[edge_j])
    E = lie.between(dim, measurements, T)      # theta wrapped; 3D: unit quaternion, qw >= 0
    return T, (E if dim == 2 else E[:, :6])


def jacobians(dim: int, T: np.ndarray, r: np.ndarray):
    """``J_i, J_j`` ``(m, d, d)`` of g2o's error from the relative poses and residuals."""
    d = lie.tangent_size(dim)
    D = np.zeros((r.shape[0], d, d))
    if dim == 2:
        D[:, :2, :2] = lie.rot2(r[:, 2])
        D[:, 2, 2] = 1.0
        Adi = se2_adjoint_inv(T)
    else:
        v = r[:, 3:]
        w = np.sqrt(np.maximum(1.0 - np.einsum("ki,ki->k", v, v), 0.0))
        D[:, :3, :3] = lie.quat_to_rotmat(np.concatenate([v, w[:, None]], axis=1))
        D[:, 3:, 3:] = 0.5 * (w[:, None, None] * np.eye(3) + lie.hat3(v))
        Adi = se3_adjoint_inv(T)
    return -D @ Adi, D


def linearize(dim: int, poses: np.ndarray, edge_i, edge_j, measurements):
    """Residuals ``(m, d)`` and Jacobians ``J_i, J_j`` ``(m, d, d)`` in g2o's convention."""
    T, r = relative_and_residuals(dim, poses, edge_i, edge_j, measurements)
    return (r, *jacobians(dim, T, r))

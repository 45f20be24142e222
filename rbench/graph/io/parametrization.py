"""How each file format states an edge's information, and the exact conversion to rbench's
one convention: the information of ``r = Log(Z^-1 Xi^-1 Xj)``, translation first.

Every conversion is ``Omega = J^T Omega_file J`` with ``J = d(file's error)/d(r)`` at zero
error (the information is a statement about small errors):

``g2o`` ``EDGE_SE2``
    g2o's error is the plain ``(x, y, theta)`` of ``Z^-1 Xi^-1 Xj``; at zero error that is
    the log map to first order: ``J = I``.
``g2o`` ``EDGE_SE3:QUAT``
    g2o's error is the translation and the vector part of the unit quaternion of
    ``Z^-1 Xi^-1 Xj``; ``q_vec ~= omega / 2``, so ``J = diag(1, 1, 1, 1/2, 1/2, 1/2)``: the
    rotation block is 1/4 of the file's, the cross block 1/2 (exact in floating point).
    GTSAM's ``readG2o`` applies the file's numbers to its rotation vector directly (4x).
``toro`` (TORO, HOG-Man) ``EDGE2`` / ``EDGE3``
    Information on ``(x, y, theta)`` / ``(x, y, z, roll, pitch, yaw)`` of the error transform
    ``Z^-1 Xi^-1 Xj`` (2D entries ``I11 I12 I22 I33 I13 I23``; 3D a row-major upper
    triangle).  Small Euler angles of a small rotation equal its rotation vector: ``J = I``.
``isam`` (iSAM) ``EDGE2`` / ``ODOMETRY`` / ``EDGE3``
    iSAM's loader reads the numbers as the upper-triangular **square-root information** ``S``
    (``Omega_file = S^T S``) of iSAM's error ``vector(Xi^-1 Xj) - vector(Z)``: the
    difference of translations (in pose i's frame) and of angles (theta; roll, pitch, yaw).
    ``Z Exp(r)`` moves the translation by ``R_Z rho`` and the Euler angles by
    ``W(roll, pitch) omega``, so ``J = blockdiag(R_Z, 1)`` in 2D and
    ``blockdiag(R_Z, W)`` in 3D, evaluated at the measurement.  The square root is not a
    guess: against the noise-free ground truth the residual spread of city10000.txt is
    sigma = (0.0199, 0.0199, 0.0100) for stated values (50, 50, 100), of
    manhattanOlson3500.txt 0.0225 for 44.72 (docs/formats.md).

A file with 3D ``EDGE3`` lines without information gets the identity (iSAM's rule).
"""
from __future__ import annotations

import numpy as np

from rbench.numerics import lie
from rbench.graph.io.text import upper_to_matrix

# g2o EDGE_SE3:QUAT: d(file error)/d(tangent) at zero error
_G2O_SE3_SCALE = np.array([1.0, 1.0, 1.0, 0.5, 0.5, 0.5])

# TORO 2D order (I11 I12 I22 I33 I13 I23) -> row-major upper triangle (I11 I12 I13 I22 I23 I33)
TORO2D_TO_UPPER = np.array([0, 1, 4, 2, 5, 3])
UPPER_TO_TORO2D = np.argsort(TORO2D_TO_UPPER)


def toro2d_entries_to_upper(vals: np.ndarray) -> np.ndarray:
    """TORO's six 2D information entries -> g2o's row-major upper triangle."""
    return vals[..., TORO2D_TO_UPPER]


def upper_to_toro2d_entries(vals: np.ndarray) -> np.ndarray:
    return vals[..., UPPER_TO_TORO2D]


def sqrt_upper_to_information(vals: np.ndarray, d: int) -> np.ndarray:
    """``S^T S`` for upper-triangular ``S`` given row-major (iSAM's square-root form)."""
    S = np.zeros((vals.shape[0], d, d))
    iu = np.triu_indices(d)
    S[:, iu[0], iu[1]] = vals
    return np.einsum("mki,mkj->mij", S, S)


def file_information(upper: np.ndarray, d: int, dialect: str | None) -> np.ndarray:
    """The information matrix the file states, in the file's own error parametrization.
    ``upper`` is in row-major upper-triangle order (TORO 2D already permuted)."""
    if dialect == "isam":
        return sqrt_upper_to_information(upper, d)
    return upper_to_matrix(upper, d)


def euler_rate_matrix(roll: np.ndarray, pitch: np.ndarray) -> np.ndarray:
    """``W`` with ``d(roll, pitch, yaw) = W d(omega)`` for ``R = Rz Ry Rx`` perturbed on the
    right, ``R Exp(omega)`` (omega in the body frame).  Shape ``(..., 3, 3)``."""
    sr, cr = np.sin(roll), np.cos(roll)
    cp, tp = np.cos(pitch), np.tan(pitch)
    z, o = np.zeros_like(roll), np.ones_like(roll)
    return np.stack([np.stack([o, sr * tp, cr * tp], -1),
                     np.stack([z, cr, -sr], -1),
                     np.stack([z, sr / cp, cr / cp], -1)], -2)


def isam_jacobian(dim: int, meas_params: np.ndarray) -> np.ndarray:
    """``J = d(iSAM error)/d(r)`` at the measurement; ``meas_params`` are the file's
    ``(x, y, theta)`` or ``(x, y, z, roll, pitch, yaw)``."""
    m = meas_params.shape[0]
    if dim == 2:
        J = np.zeros((m, 3, 3))
        J[:, :2, :2] = lie.rot2(meas_params[:, 2])
        J[:, 2, 2] = 1.0
        return J
    J = np.zeros((m, 6, 6))
    roll, pitch, yaw = meas_params[:, 3], meas_params[:, 4], meas_params[:, 5]
    J[:, :3, :3] = lie.euler_to_rotmat(roll, pitch, yaw)
    J[:, 3:, 3:] = euler_rate_matrix(roll, pitch)
    return J


def to_tangent(info_file: np.ndarray, dim: int, family: str, dialect: str | None,
               meas_params: np.ndarray) -> np.ndarray:
    """rbench's information from the file's (see module doc)."""
    if family == "g2o":
        if dim == 2:
            return info_file
        s = _G2O_SE3_SCALE
        return info_file * s[:, None] * s[None, :]
    if dialect == "isam":
        J = isam_jacobian(dim, meas_params)
        out = np.einsum("mki,mkl,mlj->mij", J, info_file, J)
        return 0.5 * (out + np.swapaxes(out, 1, 2))
    return info_file


def from_tangent(info: np.ndarray, dim: int, family: str) -> np.ndarray:
    """The file's information for rbench's (writers: g2o and TORO, exact inverses)."""
    if family == "g2o" and dim == 3:
        s = 1.0 / _G2O_SE3_SCALE
        return info * s[:, None] * s[None, :]
    if family in ("g2o", "toro"):
        return info
    raise ValueError(f"no writer for {family!r}")

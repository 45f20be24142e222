"""How each file format parametrizes an edge's information, and the exact conversion to
rbench's one convention (information of ``r = Log(Z^-1 Xi^-1 Xj)``, translation first).

The conversions are Jacobians at zero error, ``Omega_tangent = J^T Omega_file J`` with
``J = d(file error)/d(tangent error)``:

* g2o ``EDGE_SE2``: g2o's error is the plain ``(x, y, theta)`` of ``Z^-1 Xi^-1 Xj``; at zero
  error its derivative with respect to the log map is the identity.  ``J = I`` (exact).
* g2o ``EDGE_SE3:QUAT``: g2o's error is the translation and the *vector part of the unit
  quaternion* of ``Z^-1 Xi^-1 Xj``; ``q_vec ~= omega / 2``, so ``J = diag(1, 1, 1, 1/2, 1/2,
  1/2)`` and the rotation block of rbench's information is 1/4 of the file's (exact in
  floating point: powers of two).  GTSAM's ``readG2o`` skips this factor.
* TORO ``EDGE2``: entries ``I11 I12 I22 I33 I13 I23``, a permutation only (``J = I``).
* iSAM ``EDGE2``/``ODOMETRY``: g2o's entry order; ``J = I``.
* TORO/iSAM ``EDGE3``: ``x y z roll pitch yaw``; small Euler angles of the error transform
  equal its rotation vector to first order, so ``J = I`` (see the README for the evidence
  from sphere2500.g2o vs sphere2500.txt).
"""
from __future__ import annotations

import numpy as np

# g2o EDGE_SE3:QUAT: d(file error)/d(tangent) at zero error
_G2O_SE3_SCALE = np.array([1.0, 1.0, 1.0, 0.5, 0.5, 0.5])

# TORO 2D order -> row-major upper triangle: file (I11 I12 I22 I33 I13 I23) to
# (I11 I12 I13 I22 I23 I33)
TORO2D_TO_UPPER = np.array([0, 1, 4, 2, 5, 3])
UPPER_TO_TORO2D = np.argsort(TORO2D_TO_UPPER)


def g2o_se3_to_tangent(info_file: np.ndarray) -> np.ndarray:
    """Information on g2o's (t, q_vec) error -> information on (rho, omega)."""
    s = _G2O_SE3_SCALE
    return info_file * s[:, None] * s[None, :]


def tangent_to_g2o_se3(info: np.ndarray) -> np.ndarray:
    """Inverse of :func:`g2o_se3_to_tangent` (exact)."""
    s = 1.0 / _G2O_SE3_SCALE
    return info * s[:, None] * s[None, :]


def toro2d_entries_to_upper(vals: np.ndarray) -> np.ndarray:
    """TORO's six 2D information entries -> g2o's row-major upper triangle."""
    return vals[..., TORO2D_TO_UPPER]


def upper_to_toro2d_entries(vals: np.ndarray) -> np.ndarray:
    return vals[..., UPPER_TO_TORO2D]

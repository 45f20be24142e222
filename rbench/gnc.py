"""Graduated non-convexity (Yang, Antonante, Tzoumas, Carlone, "Graduated Non-Convexity for
Robust Spatial Perception", RA-L 2020): the control-parameter schedule and weights, as pure
functions shared by every adapter that runs GNC as an outer loop (NumPy, g2o).

Notation: ``x2`` is the squared whitened residual ``x^2 = r^T Omega r`` of each edge,
``cbar`` the TLS / GM threshold in sigma units (``cbar2 = cbar**2``), ``mu`` the control
parameter.  GTSAM (GncOptimizer, 4.3.0) calls it lambda and states thresholds as a cost
``barcSq = cbar**2 / 2``; with that substitution its formulas are exactly these (checked in
``../shared/reference/kernel-conventions.md`` section 4).

* GNC-TLS (paper eq. 14): ``w = 1`` if ``x2 <= mu/(mu+1) cbar2``; ``w = 0`` if
  ``x2 >= (mu+1)/mu cbar2``; otherwise ``w = cbar/x sqrt(mu(mu+1)) - mu``.
  ``mu0 = cbar2 / (2 max x2 - cbar2)``; ``mu <- step * mu``; converged when every weight
  is binary (within ``weights_tol``).
* GNC-GM (paper eq. 12): ``w = (mu cbar2 / (x2 + mu cbar2))^2``; ``mu0 = 2 max x2 / cbar2``;
  ``mu <- max(1, mu / step)``; converged once ``mu == 1`` has been used.
"""
from __future__ import annotations

import numpy as np

MU_MIN = 1e-6  # GTSAM's clamp of the initial TLS parameter


def initial_mu(loss: str, x2: np.ndarray, cbar2: float) -> float | None:
    """``mu0`` from the residuals of the robustified edges; None when TLS has nothing to
    do (every residual already below the threshold: the least-squares solution stands)."""
    x2 = np.asarray(x2, float)
    if x2.size == 0:
        return None
    if loss == "tls":
        big = x2[x2 > 0.5 * cbar2]
        if big.size == 0:
            return None
        return max(MU_MIN, float(np.min(cbar2 / (2.0 * big - cbar2))))
    return max(1.0, float(2.0 * np.max(x2) / cbar2))


def weights(loss: str, x2: np.ndarray, mu: float, cbar2: float) -> np.ndarray:
    """GNC weights of the robustified edges at control parameter ``mu``."""
    x2 = np.asarray(x2, float)
    if loss == "tls":
        lo, hi = mu / (mu + 1.0) * cbar2, (mu + 1.0) / mu * cbar2
        w = np.empty_like(x2)
        inner = x2 <= lo
        outer = x2 >= hi
        mid = ~inner & ~outer
        w[inner], w[outer] = 1.0, 0.0
        w[mid] = np.sqrt(cbar2 * mu * (mu + 1.0) / x2[mid]) - mu
        return np.clip(w, 0.0, 1.0)
    a = mu * cbar2
    return (a / (x2 + a)) ** 2


def update_mu(loss: str, mu: float, step: float) -> float:
    return mu * step if loss == "tls" else max(1.0, mu / step)


def converged(loss: str, w: np.ndarray, mu_used: float, weights_tol: float = 1e-4) -> bool:
    """TLS: all weights binary; GM: the final parameter mu = 1 has been applied."""
    if loss == "tls":
        return bool(np.all((w <= weights_tol) | (w >= 1.0 - weights_tol)))
    return mu_used <= 1.0

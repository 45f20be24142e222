"""The numbers answers are judged by: a method's own objective at some poses (the record's
objective diagnostic, the guarded preset's two guards) and how an answer fits the edges a
method does not robustify (the answer guard, :mod:`rbench.run.guard`)."""
from __future__ import annotations

import dataclasses

import numpy as np

from rbench.numerics import chi2
from rbench.robust.methods import MethodSpec

#: the chi-square probability of the gate a loop closure must pass to count as kept by an
#: answer (:func:`known_inlier_fit`)
KEPT_GATE_PROB = 0.99


def objective(graph, method: MethodSpec, poses: np.ndarray) -> float | None:
    """``method``'s own objective at ``poses``, ``1/2 sum rho(x^2)`` over the edges it
    robustifies (its canonical kernel; GNC-TLS / GNC-GM: TLS / Geman-McClure at its
    threshold, the objective GNC minimises) plus ``1/2 sum x^2`` over the others, in
    rbench's Log residual -- GTSAM's cost convention.  None for methods whose objective has
    variables of its own or changes during the solve (switchable constraints,
    max-mixture, adaptive kernels, plugins) and for ``pcm+`` methods (PCM's choice is not
    a cost)."""
    if method.prefilter is not None or method.strategy not in ("irls", "gnc"):
        return None
    x2 = graph.mahalanobis_sq(poses)
    robust = method.robust_mask(graph)
    rho = method.make_kernel(graph.tangent_dim).rho(x2[robust])[0]
    return float(0.5 * (np.sum(rho) + np.sum(x2[~robust])))


@dataclasses.dataclass(frozen=True)
class Fit:
    """How an answer fits the edges a method does not robustify -- odometry and priors,
    inliers by assumption -- and how many robustified loop closures it keeps
    (:func:`known_inlier_fit`): ``strain`` (the known inliers' sum of x^2), ``kept`` (loop
    closures with x^2 <= chi2.ppf(0.99, d)), ``outside`` (known inliers with x^2 above that
    gate: those the answer would reject were they robustified), ``largest`` (the largest
    known inlier's x^2), ``known`` (their number) and ``gate`` (the x^2 of the gate)."""

    strain: float
    kept: int
    outside: int
    largest: float
    known: int
    gate: float


def known_inlier_fit(graph, method: MethodSpec, poses) -> Fit:
    """:class:`Fit` of ``poses`` on ``graph`` under ``method``'s robust mask.  At the clean
    optimum of every standard dataset but torus3D no known inlier is outside the gate
    (BENCHMARKS.md "Guarded robust start"); an answer bent by accepted outliers pushes
    odometry edges past it."""
    x2 = graph.mahalanobis_sq(poses)
    robust = method.robust_mask(graph)
    gate = chi2.ppf(KEPT_GATE_PROB, graph.tangent_dim)
    known = x2[~robust]
    return Fit(float(np.sum(known)), int(np.count_nonzero(x2[robust] <= gate)),
               int(np.count_nonzero(known > gate)), float(known.max(initial=0.0)),
               int(known.size), float(gate))

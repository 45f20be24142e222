"""Cross-library agreement: the same instance, the same canonical method, every back-end
(run by :func:`rbench.api.crosscheck`; this module holds the comparisons).

This is the evidence that the mapping layer is right.  Libraries do not define the residual
alike (GTSAM: Log(Z⁻¹Xi⁻¹Xj); g2o and rbench's Ceres helper: g2o's chart, docs/
conventions.md), so each library is compared with the NumPy engine run in *that library's*
residual convention (its ``residual`` attribute, default ``"log"``): whatever difference is
left is the library's solver, and for robust methods its kernel.  Rows also give the
distance to NumPy in rbench's own convention, which is what the conventions explain.

``l2`` runs on the clean graph (the outlier-free optimum); every other method on the
corrupted instance.  GNC runs GTSAM's schedule everywhere by default (``gnc_schedule``),
since GTSAM's ``GncLMOptimizer`` has no other and the point is like-for-like.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from rbench.numerics import lie
from rbench.graph import metrics

DEFAULT_METHODS = ("l2", "huber", "cauchy", "gnc-tls")
#: two runs of one method from one start on one objective (same residual convention) whose
#: final costs differ by more than this, relatively, ended at different minima (the
#: crosscheck's solves are tight, rel_cost_tol 1e-12: the same minimum agrees to ~1e-9)
COST_RTOL = 1e-6


def pose_difference(dim: int, a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """Largest translation (m) and rotation (deg) difference between two pose sets (same
    gauge, no alignment)."""
    dt = np.linalg.norm(lie.translations(dim, a) - lie.translations(dim, b), axis=1)
    rel = lie.between(dim, a, b)
    if dim == 2:
        ang = np.abs(lie.wrap_angle(rel[:, 2]))
    else:
        ang = np.linalg.norm(lie.so3_log_quat(rel[:, 3:]), axis=1)
    return float(dt.max(initial=0.0)), float(np.degrees(ang.max(initial=0.0)))


def compare(graph, res, base, base_log) -> dict:
    """How far ``res`` (a SolveResult) lands from the NumPy runs ``base`` (same residual
    convention) and ``base_log`` (rbench's): largest pose differences, aligned ATE
    between the two, relative cost difference, loop closures classified differently at
    weight 0.5 (None when either has no weights)."""
    out: dict[str, Any] = {}
    for tag, b in (("", base), ("_log", base_log)):
        dt, dr = pose_difference(graph.dim, res.poses, b.poses)
        out[f"dpose_m{tag}"], out[f"drot_deg{tag}"] = dt, dr
    out["ate_between_m"] = metrics.ate(graph.dim, res.poses, base.poses).trans_rmse_m
    out["cost_rel"] = (res.cost - base.cost) / max(abs(base.cost), 1e-300)
    if res.weights is not None and base.weights is not None:
        m = graph.loop_mask
        out["inliers_differ"] = int(np.count_nonzero((res.weights[m] > 0.5)
                                                     != (base.weights[m] > 0.5)))
    first, first_base = _first_cost(res), _first_cost(base)
    if first is not None and first_base is not None:
        out["first_cost_rel"] = (first - first_base) / max(abs(first_base), 1e-300)
    finished = all(_status(r) == "converged" for r in (res, base))
    out["flag"] = flag(out["cost_rel"], out.get("inliers_differ"), finished,
                       out.get("first_cost_rel"))
    return out


def _first_cost(res) -> float | None:
    """The final cost of the first solve of GNC's reference loop (least squares, every
    weight 1; ``extra["gnc_first_cost"]``, recorded by rbench's loop and by the GTSAM
    adapter alike), None for any other method."""
    first = (res.extra or {}).get("gnc_first_cost")
    return None if first is None else float(first)


def _status(res) -> str:
    return getattr(res.status, "value", str(res.status))


def flag(cost_rel: float, inliers_differ: int | None, finished: bool = True,
         first_cost_rel: float | None = None) -> str | None:
    """Why two runs of one method from one start on one objective disagree (None: they
    agree): ``"cost"`` -- their final costs differ beyond :data:`COST_RTOL`, so (at least)
    one library's solver stopped at a different minimum; ``"inliers"`` -- the same cost
    but loop closures classified differently; ``"unfinished"`` -- either, where not both
    converged (an iteration cap or a time limit stopped one): then the two are not minima
    and the difference says nothing about the libraries; ``"first-solve"`` -- either,
    where GNC's reference loop already ended its first solve (least squares with every
    outlier at weight 1, ``first_cost_rel``) at different costs: each library's own LM
    stopped at a different point of that ill-posed problem (GTSAM's LM gives up at its
    lambda bound, Ceres' runs on to a lower cost), so the two loops started from
    different weights -- the same algorithm, parted by the inner solver, not the
    mapping (docs/crosscheck.md "Where libraries part").  A non-finite cost is ``"cost"``."""
    if not np.isfinite(cost_rel) or abs(cost_rel) > COST_RTOL:
        kind = "cost"
    elif inliers_differ:
        kind = "inliers"
    else:
        return None
    if not finished:
        return "unfinished"
    if first_cost_rel is not None and not abs(first_cost_rel) <= COST_RTOL:
        return "first-solve"
    return kind


def flag_text(method: str, adapter: str, baseline: str, cost: float, base_cost: float,
              cost_rel: float, kind: str, statuses: tuple[str, str] | None = None,
              first_cost_rel: float | None = None) -> str:
    """One line saying what :func:`flag` found, for ``rbench crosscheck`` (``statuses``:
    the run's and the baseline's, for ``"unfinished"``; ``first_cost_rel`` for
    ``"first-solve"``)."""
    if kind == "first-solve":
        return (f"{method} on {adapter}: cost {cost:.6g} against {baseline}'s "
                f"{base_cost:.6g} ({cost_rel:+.2e} relative), but GNC's first solve (least "
                f"squares, every loop closure at weight 1) already ended "
                f"{first_cost_rel:+.2e} apart: each library's own LM stops elsewhere on "
                f"that ill-posed problem, so the outer loops start from different weights "
                f"-- the inner solver, not the mapping")
    if kind == "inliers":
        return (f"{method} on {adapter}: the same cost as {baseline} but loop closures "
                f"classified differently (inliers_differ)")
    if kind == "unfinished":
        run, base = statuses or ("?", "?")
        return (f"{method} on {adapter}: cost {cost:.6g} against {baseline}'s "
                f"{base_cost:.6g} ({cost_rel:+.2e} relative), but not both converged "
                f"({adapter} {run}, {baseline} {base}): not a comparison of minima -- raise "
                f"--max-iterations (or the time limit) to compare")
    lower = adapter if cost < base_cost else baseline
    return (f"{method} on {adapter}: cost {cost:.6g} against {baseline}'s {base_cost:.6g} "
            f"({cost_rel:+.2e} relative) from the same start on the same objective -- "
            f"different minima; {lower}'s is lower")

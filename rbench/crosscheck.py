"""Cross-library agreement: the same instance, the same canonical method, every back-end.

This is the evidence that the mapping layer is right.  Libraries do not define the residual
alike (GTSAM: Log(Z⁻¹Xi⁻¹Xj); g2o and rbench's Ceres helper: g2o's chart, README
"Conventions"), so each library is compared with the NumPy engine run in *that library's*
residual convention (its ``residual`` attribute, default ``"log"``): whatever difference is
left is the library's solver, and for robust methods its kernel.  Rows also give the
distance to NumPy in rbench's own convention, which is what the conventions explain.

``l2`` runs on the clean graph (the outlier-free optimum); every other method on the
corrupted instance.  GNC runs GTSAM's schedule everywhere by default (``gnc_schedule``),
since GTSAM's ``GncLMOptimizer`` has no other and the point is like-for-like.
"""
from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from . import lie, metrics
from .adapter import SolveOptions, discover
from .methods import MethodSpec

DEFAULT_METHODS = ("l2", "huber", "cauchy", "gnc-tls")


def adapter_residual(adapter) -> str:
    """The residual convention a back-end's library uses (``"log"`` or ``"g2o"``)."""
    return getattr(adapter, "residual", "log")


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


def crosscheck(clean, corrupted, methods=DEFAULT_METHODS, adapters=None,
               options: SolveOptions | None = None, gnc_schedule: str = "gtsam",
               reference=None, with_poses: bool = False) -> list[dict[str, Any]]:
    """One row per (method, back-end) plus the NumPy rows in each convention used.

    Parameters
    ----------
    clean, corrupted : PoseGraph
        The outlier-free graph (for ``l2``) and the corrupted instance (other methods).
    methods : names for :meth:`MethodSpec.parse`
    adapters : names, default every available adapter
    reference : poses, optional
        For ATE (default: ``clean.ground_truth``, else no ATE).
    with_poses : bool
        Also put each solution's poses in its row (``"poses"``), for further checks.
    """
    # tight: g2o's LM at 1e-10 stops 6.6e-6 m short of the 3D optimum along a flat direction
    options = options or SolveOptions(rel_cost_tol=1e-12, max_iterations=500)
    found = discover()
    names = list(adapters) if adapters is not None else \
        [n for n, la in found.items() if la.obj is not None and la.obj.available().ok]
    ref = clean.ground_truth if reference is None else reference
    numpy = found["numpy"].obj
    rows: list[dict[str, Any]] = []
    for mname in methods:
        method = MethodSpec.parse(mname)
        if method.strategy == "gnc":
            method = dataclasses.replace(method, gnc_schedule=gnc_schedule)
        graph = clean if method.kernel == "l2" and method.strategy == "irls" else corrupted
        baselines: dict[str, Any] = {}

        def baseline(conv: str):
            if conv not in baselines:
                baselines[conv] = numpy.solve(graph, method,
                                              dataclasses.replace(options, residual=conv))
                rows.append(_row(mname, f"numpy ({conv})", conv, graph, baselines[conv],
                                 None, None, ref, with_poses))
            return baselines[conv]

        baseline("log")
        for a in names:
            if a == "numpy":
                continue
            la = found.get(a)
            if la is None or la.obj is None:
                rows.append({"method": mname, "adapter": a, "status": "unavailable",
                             "message": la.error if la else "not installed"})
                continue
            ok = la.obj.supports(method)
            if ok is not True:
                rows.append({"method": mname, "adapter": a, "status": "unsupported",
                             "message": str(ok)})
                continue
            conv = adapter_residual(la.obj)
            base = baseline(conv)
            try:
                res = la.obj.solve(graph, method, dataclasses.replace(options, residual=conv))
            except Exception as exc:  # one failing library must not hide the others
                rows.append({"method": mname, "adapter": a, "status": "failed",
                             "message": f"{type(exc).__name__}: {exc}"})
                continue
            rows.append(_row(mname, a, conv, graph, res, base, baselines["log"], ref,
                             with_poses))
    return rows


def _row(method, adapter, conv, graph, res, base, base_log, ref, with_poses) -> dict[str, Any]:
    row: dict[str, Any] = {"method": method, "adapter": adapter, "residual": conv,
                           "status": res.status.value, "iterations": res.iterations,
                           "time_s": res.solver_time_s, "cost": res.cost}
    if with_poses:
        row["poses"] = res.poses
    if ref is not None:
        row["ate_m"] = metrics.ate(graph.dim, res.poses, ref).trans_rmse_m
    if res.weights is not None and graph.n_outliers:
        d = metrics.detection(graph.is_outlier, res.weights, mask=graph.loop_mask)
        row.update(precision=d.precision, recall=d.recall)
    for tag, b in (("", base), ("_log", base_log)):
        if b is None:
            continue
        dt, dr = pose_difference(graph.dim, res.poses, b.poses)
        row[f"dpose_m{tag}"], row[f"drot_deg{tag}"] = dt, dr
    if base is not None:
        row["ate_between_m"] = metrics.ate(graph.dim, res.poses, base.poses).trans_rmse_m
        row["cost_rel"] = (res.cost - base.cost) / max(abs(base.cost), 1e-300)
        if res.weights is not None and base.weights is not None:
            row["inliers_differ"] = int(np.count_nonzero(
                (res.weights[graph.loop_mask] > 0.5) != (base.weights[graph.loop_mask] > 0.5)))
    return row

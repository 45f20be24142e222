"""Reference trajectories: what every ATE is measured against, and how sound it is.

Kinds (``RunSpec.reference`` / ``rbench run --reference``):

``auto`` (default)
    The clean graph's ground truth if it has one, else the clean graph's L2 optimum, else
    none.  "Clean" is the outlier-free graph: the registry dataset an instance was built
    from (in memory, or matched for a file, :mod:`rbench.graph.instance`), or a labelled file
    without its labelled outliers.
``ground-truth`` / ``clean-l2-optimum``
    One of the two, required (an error if the instance has none).
``l2-optimum-of-input``
    The L2 optimum of the graph as given, outliers included.  Only meaningful for an input
    known to be outlier-free; never chosen unless asked for.
``none``
    No ATE.
a file path
    Poses read from the file (``user-file``): a TUM trajectory (timestamp = vertex id, as
    ``rbench run -o`` writes), a g2o/TORO file's vertices, or a ground-truth layout of
    :mod:`rbench.graph.io.groundtruth`.

An L2 optimum is computed once per graph content (NumPy LM at :data:`REFERENCE_OPTIONS`),
cross-checked against GTSAM's LM on the same problem, and cached with both solves'
numbers under ``$RBENCH_CACHE/references-v2/<content hash>.npz``.  It is *ok* when the
NumPy solve converged and GTSAM agrees within :data:`COST_REL_TOL` / :data:`POSE_TOL`.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from rbench.graph import registry
from rbench.solve.interface import SolveOptions, Status, get_adapter
from rbench.errors import ConfigError
from rbench.robust.methods import MethodSpec
from rbench.run.record import ReferenceQuality

KINDS = ("auto", "ground-truth", "clean-l2-optimum", "l2-optimum-of-input", "none")

REFERENCE_OPTIONS = SolveOptions(rel_cost_tol=1e-12, max_iterations=200)
"""How an L2 optimum is computed (NumPy LM, tight tolerance)."""

COST_REL_TOL = 1e-6
"""Largest |GTSAM cost - rbench cost| / rbench cost for a sound L2 reference."""
POSE_TOL = 1e-3
"""Largest pose-coordinate difference (m, rad) between GTSAM's and rbench's L2 optimum."""


@dataclasses.dataclass(frozen=True)
class Reference:
    poses: np.ndarray | None
    quality: ReferenceQuality


NONE = Reference(None, ReferenceQuality())


def l2_optimum(graph, cache: bool = True, kind: str = "clean-l2-optimum",
               source: str | None = None) -> Reference:
    """The L2 optimum of ``graph`` with its quality (see the module doc)."""
    path = registry.cache_dir() / "references-v2" / f"{graph.content_hash()}.npz"
    if cache and path.exists():
        with np.load(path) as z:
            poses, info = z["poses"], {k: z[k].item() for k in z.files if k != "poses"}
    else:
        r = get_adapter("numpy").solve(graph, MethodSpec("l2"), REFERENCE_OPTIONS)
        poses = r.poses
        info = {"status": r.status.value, "iterations": int(r.iterations),
                "cost": float(r.cost), **gtsam_check(graph, r.poses, r.cost)}
        if cache:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(".tmp.npz")
            np.savez(tmp, poses=poses, **{k: np.asarray(v) for k, v in info.items()})
            tmp.replace(path)
    return Reference(poses, quality_of(info, kind, source))


def quality_of(info: dict, kind: str, source: str | None) -> ReferenceQuality:
    """Judge a reference solve's cached numbers."""
    notes = []
    ok = info["status"] == Status.CONVERGED.value
    if not ok:
        notes.append(f"the reference L2 solve ended {info['status']} after "
                     f"{info['iterations']} iterations")
    rel, diff = info.get("gtsam_cost_rel"), info.get("gtsam_max_pose_diff")
    if "gtsam_error" in info:
        notes.append(f"no GTSAM cross-check ({info['gtsam_error']})")
    elif rel is not None:
        if abs(rel) > COST_REL_TOL or diff > POSE_TOL:
            ok = False
            notes.append(f"GTSAM's L2 optimum disagrees: cost {rel:+.3g} relative, poses up "
                         f"to {diff:.3g} apart (tolerances {COST_REL_TOL:g}, {POSE_TOL:g})")
    return ReferenceQuality(kind=kind, source=source, ok=ok, status=info["status"],
                            iterations=int(info["iterations"]),
                            gtsam_cost_rel=None if rel is None else float(rel),
                            gtsam_max_pose_diff=None if diff is None else float(diff),
                            note="; ".join(notes))


def gtsam_check(graph, poses, cost) -> dict:
    """GTSAM's LM optimum of the same L2 problem against rbench's: relative cost difference
    (positive: GTSAM's is higher) and the largest pose-coordinate difference."""
    try:
        g = get_adapter("gtsam").solve(graph, MethodSpec("l2"), REFERENCE_OPTIONS)
    except Exception as exc:  # GTSAM missing or failing must not stop a run
        return {"gtsam_error": f"{type(exc).__name__}: {exc}"}
    return {"gtsam_cost_rel": float((g.cost - cost) / max(abs(cost), 1e-300)),
            "gtsam_max_pose_diff": float(np.max(np.abs(g.poses - poses), initial=0.0))}


def ground_truth(graph, source: str | None) -> Reference:
    return Reference(np.asarray(graph.ground_truth), ReferenceQuality(
        kind="ground-truth", source=source, ok=True))


def from_file(path: str | Path, graph) -> Reference:
    """Poses for ``graph``'s vertices from a user's file (formats: module doc)."""
    from rbench.graph.io.groundtruth import load_ground_truth

    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"--reference {path}: no such file (nor one of {', '.join(KINDS)})")
    poses = load_ground_truth(p, graph, "auto")
    return Reference(poses, ReferenceQuality(kind="user-file", source=str(p), ok=True))


def resolve(kind: str, graph, clean, source: str | None, cache: bool = True) -> Reference:
    """The reference for an instance (``graph`` solved, ``clean`` its outlier-free graph
    or None) per ``kind`` (module doc)."""
    if kind not in KINDS:
        return from_file(kind, graph)
    if kind == "none":
        return NONE
    if kind == "l2-optimum-of-input":
        return l2_optimum(graph, cache, kind, graph.name)
    if kind in ("auto", "ground-truth") and clean is not None and clean.ground_truth is not None:
        return ground_truth(clean, source)
    if kind == "ground-truth":
        raise ConfigError(f"--reference ground-truth: {graph.name or 'the graph'} has no "
                          "ground truth")
    if clean is None:
        if kind == "clean-l2-optimum":
            raise ConfigError(f"--reference clean-l2-optimum: the outlier-free graph of "
                              f"{graph.name or 'the input'} is unknown (no labels and no "
                              "matching dataset); give --labels, or --reference FILE")
        return NONE
    return l2_optimum(clean, cache, "clean-l2-optimum", source)

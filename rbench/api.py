"""A run is a pure function from a :class:`RunSpec` to a plain record (a dict of plain
values, JSON-ready): load the dataset, corrupt it, solve with one adapter, measure.  Sweeps,
the result store and the CLI all call :func:`run`."""
from __future__ import annotations

import dataclasses
import platform
from typing import Any

import numpy as np

from . import __version__, metrics, registry
from .adapter import SolveOptions, Status, get_adapter
from .methods import MethodSpec
from .model import EdgeKind
from .outliers import OutlierSpec, inject

DEFAULT_DATASET = "manhattan2d-1k"


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """Everything that defines one run (its canonical dict is its identity)."""

    dataset: str = DEFAULT_DATASET
    outliers: OutlierSpec | None = None
    method: MethodSpec = dataclasses.field(default_factory=MethodSpec)
    adapter: str = "numpy"
    options: SolveOptions = dataclasses.field(default_factory=SolveOptions)

    def to_dict(self) -> dict[str, Any]:
        return {"dataset": self.dataset,
                "outliers": None if self.outliers is None else self.outliers.to_dict(),
                "method": self.method.to_dict(), "adapter": self.adapter,
                "options": dataclasses.asdict(self.options)}


def prepare(spec: RunSpec):
    """The (possibly corrupted) graph a spec solves."""
    g = registry.load_dataset(spec.dataset)
    if spec.outliers is not None:
        g = inject(g, spec.outliers)
    return g


REFERENCE_OPTIONS = SolveOptions(rel_cost_tol=1e-12, max_iterations=200)
"""How the outlier-free optimum is computed (NumPy LM, tight tolerance)."""


def reference(clean, cache: bool = True):
    """Reference trajectory of a clean (outlier-free) graph: its ground truth where the
    dataset has one, else its L2 optimum.  Returns ``(poses, kind)`` with kind
    ``"ground-truth"`` or ``"clean-l2-optimum"``.

    The optimum is computed once per graph content (NumPy LM at
    :data:`REFERENCE_OPTIONS`), cross-checked against GTSAM's LM on the same problem, and
    cached under ``$RBENCH_CACHE/references/<content hash>.npz`` with the check's numbers
    (:func:`reference_check`)."""
    if clean.ground_truth is not None:
        return clean.ground_truth, "ground-truth"
    path = registry.cache_dir() / "references" / f"{clean.content_hash()}.npz"
    if cache and path.exists():
        with np.load(path) as z:
            return z["poses"], "clean-l2-optimum"
    r = get_adapter("numpy").solve(clean, MethodSpec("l2"), REFERENCE_OPTIONS)
    check = reference_check(clean, r.poses, r.cost)
    if cache:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp.npz")
        np.savez(tmp, poses=r.poses, **{k: np.asarray(v) for k, v in check.items()})
        tmp.replace(path)
    return r.poses, "clean-l2-optimum"


def reference_check(clean, poses, cost) -> dict[str, float]:
    """GTSAM's LM optimum of the same clean problem against rbench's: relative cost
    difference (positive: GTSAM's is higher) and the largest pose-coordinate difference."""
    try:
        g = get_adapter("gtsam").solve(clean, MethodSpec("l2"), REFERENCE_OPTIONS)
    except Exception as exc:  # GTSAM missing or failing must not stop a run
        return {"gtsam_error": f"{type(exc).__name__}: {exc}"}
    return {"gtsam_cost_rel": float((g.cost - cost) / max(abs(cost), 1e-300)),
            "gtsam_max_pose_diff": float(np.max(np.abs(g.poses - poses), initial=0.0))}


@dataclasses.dataclass(frozen=True)
class RunOutcome:
    """What :func:`run` returns: the plain ``record`` (JSON-ready; what stores and reports
    keep) and, for writing files, the solved ``graph``, the adapter's ``result``
    (:class:`~rbench.adapter.SolveResult`, None if the back-end raised) and the
    ``reference`` poses the metrics used (None if none was computed)."""

    record: dict[str, Any]
    graph: Any
    result: Any = None
    reference: np.ndarray | None = None


def run(spec: RunSpec) -> RunOutcome:
    """Execute ``spec``: prepare the graph, solve with one adapter, measure against the
    reference trajectory (:func:`reference`)."""
    graph = prepare(spec)
    adapter = get_adapter(spec.adapter)
    try:
        result = adapter.solve(graph, spec.method, spec.options)
    except Exception as exc:  # a crashed back-end is a failed run, not a crashed sweep
        record = _base_record(spec, graph)
        record.update(status=Status.FAILED.value, message=f"{type(exc).__name__}: {exc}")
        return RunOutcome(record, graph)
    # the corrupted graph carries the dataset's ground truth; otherwise solve the clean one
    ref, ref_kind = reference(graph if graph.ground_truth is not None
                              else registry.load_dataset(spec.dataset))
    record = _base_record(spec, graph)
    e = metrics.ate(graph.dim, result.poses, ref)
    rp = metrics.rpe(graph.dim, result.poses, ref)
    record.update(status=result.status.value, message=result.message,
                  iterations=result.iterations, solver_time_s=result.solver_time_s,
                  cost=result.cost, reference=ref_kind, ate_trans_m=e.trans_rmse_m,
                  ate_rot_deg=e.rot_rmse_deg, rpe_trans_m=rp.trans_rmse_m,
                  rpe_rot_deg=rp.rot_rmse_deg)
    if result.weights is not None:
        d = metrics.detection(graph.is_outlier, result.weights, mask=graph.loop_mask)
        record.update(precision=d.precision, recall=d.recall, f1=d.f1, tp=d.tp, fp=d.fp,
                      fn=d.fn)
    record["extra"] = {k: v for k, v in result.extra.items()
                       if isinstance(v, (int, float, str, bool, type(None)))}
    return RunOutcome(record, graph, result, ref)


def write_outputs(outcome: RunOutcome, directory) -> dict[str, str]:
    """Write a run's files into ``directory`` (created): ``record.json``; when the solve
    returned poses, ``trajectory.g2o`` (the solved graph with the optimized poses),
    ``trajectory.tum`` and ``reference.tum`` (TUM, timestamp = vertex id; for evo:
    ``evo_ape tum reference.tum trajectory.tum -a``) and ``weights.csv`` (one row per edge:
    index, vertex ids, kind, ground-truth outlier flag, final weight or empty).  Returns
    ``{name: path}``."""
    import csv
    import json
    from pathlib import Path

    from .io import trajectory, writer

    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"record": out / "record.json"}
    paths["record"].write_text(json.dumps(outcome.record, indent=1, default=str) + "\n")
    g, res = outcome.graph, outcome.result
    if res is not None:
        paths["trajectory_g2o"] = out / "trajectory.g2o"
        writer.write(g.replace(poses=np.asarray(res.poses, float)), paths["trajectory_g2o"])
        paths["trajectory_tum"] = out / "trajectory.tum"
        trajectory.write_tum(paths["trajectory_tum"], g.dim, res.poses, g.ids)
        if outcome.reference is not None:
            paths["reference_tum"] = out / "reference.tum"
            trajectory.write_tum(paths["reference_tum"], g.dim, outcome.reference, g.ids)
        paths["weights"] = out / "weights.csv"
        kinds = [EdgeKind(k).name.lower() for k in g.kind.tolist()]
        weights = [""] * g.n_edges if res.weights is None else \
            [repr(float(v)) for v in res.weights]
        with open(paths["weights"], "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(["edge", "from_id", "to_id", "kind", "is_outlier", "weight"])
            w.writerows(zip(range(g.n_edges), g.ids[g.edge_i].tolist(),
                            g.ids[g.edge_j].tolist(), kinds,
                            g.is_outlier.astype(int).tolist(), weights))
    return {k: str(v) for k, v in paths.items()}


def _base_record(spec: RunSpec, graph) -> dict[str, Any]:
    return {"spec": spec.to_dict(), "dataset": graph.name, "poses": graph.n_poses,
            "edges": graph.n_edges, "loop_closures": graph.n_loops,
            "outliers": graph.n_outliers, "graph_hash": graph.content_hash(),
            "method": spec.method.label, "adapter": spec.adapter, "rbench": __version__,
            "machine": platform.machine(), "numpy": np.__version__}

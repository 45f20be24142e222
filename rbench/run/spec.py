"""One run, below the door (:mod:`rbench.api`, which hands all of this on): what defines it,
executing it on a built instance, and the files it leaves.

* :class:`RunSpec` -- everything that defines a run, and its identity (:attr:`RunSpec.hash`).
* :func:`build_instance` / :func:`execute` -- the instance (:mod:`rbench.graph.instance`), then the
  solve from the run's initial guess (computed once, :func:`initial_guess_for`) through
  the solve driver (:func:`rbench.solve.driver.solve`: PCM's pre-filter for ``pcm+``
  methods, the strategy on the adapter) and the measurements, as a
  :class:`RunOutcome`.  A back-end that crashes is a ``failed`` record, never an exception.
* :func:`stub_record` -- the record of a run that did not solve (unsupported, unavailable).
* :func:`artifacts` / :func:`write_outputs` -- a run's files.

The sweep runner, the report and ``rbench check`` build on these directly: they sit below
the door, which may call them, so they must not import it.
"""
from __future__ import annotations

import dataclasses
import datetime
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from rbench.graph import instance as instance_mod
from rbench.graph import metrics
from rbench.run import guard as guard_mod
from rbench.run import presets
from rbench.run.objective import objective
from rbench.run import reference as reference_mod
from rbench.solve import driver
from rbench.solve.interface import Adapter, SolveOptions, SolveResult, Status
from rbench.errors import ConfigError, RbenchError, check_keys
from rbench.robust.methods import MethodSpec
from rbench.graph.model import EdgeKind
from rbench.graph.outliers import OutlierSpec
from rbench.run.record import RunRecord, environment, spec_hash

DEFAULT_DATASET = "manhattan2d-1k"
UNSUPPORTED, UNAVAILABLE = "unsupported", "unavailable"


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """Everything that defines one run; its canonical JSON (:meth:`to_dict`) is its
    identity (:attr:`hash`).

    ``labels``: a labels file for a file dataset (:func:`rbench.graph.instance.read_labels`).
    ``reference``: ``auto``, ``ground-truth``, ``clean-l2-optimum``,
    ``l2-optimum-of-input``, ``none`` or a file (:mod:`rbench.run.reference`).
    ``allow_disconnected``: solve graphs whose poses are not all tied to the gauge.
    ``preset``: the :mod:`rbench.run.presets` name the run was asked by (None: none); the
    method and init are then its expansion, and the preset's name is the run's label.
    ``read``: reader options the dataset is loaded with, sorted ``(name, value)`` pairs
    (a sweep's dataset keys ``skip_unknown``, ...; empty: the defaults)."""

    dataset: str = DEFAULT_DATASET
    outliers: OutlierSpec | None = None
    method: MethodSpec = dataclasses.field(default_factory=MethodSpec)
    adapter: str = "numpy"
    options: SolveOptions = dataclasses.field(default_factory=SolveOptions)
    labels: str | None = None
    reference: str = "auto"
    allow_disconnected: bool = False
    preset: str | None = None
    read: tuple = ()

    def __post_init__(self):
        object.__setattr__(self, "read", tuple(sorted(tuple(kv) for kv in self.read)))
        if self.preset is None:
            return
        p = presets.expand(self.preset)
        if p is None:
            raise ConfigError(f"unknown preset {self.preset!r}; known: "
                              f"{', '.join(presets.PRESETS)}")
        from rbench.init.strategies import InitSpec

        if self.method.label != MethodSpec.parse(p.method).label or \
                self.options.initial != InitSpec.parse(p.init).label:
            raise ConfigError(f"preset {p.name!r} is {p.method} from init {p.init!r}, not "
                              f"{self.method.label} from {self.options.initial!r}")

    @property
    def label(self) -> str:
        """What tables, plots and baselines call the run's method: the preset's name, else
        the method's label (:attr:`MethodSpec.label`)."""
        return self.preset or self.method.label

    def to_dict(self) -> dict[str, Any]:
        d = {"dataset": self.dataset,
             "outliers": None if self.outliers is None else self.outliers.to_dict(),
             "method": self.method.to_dict(), "adapter": self.adapter,
             "options": dataclasses.asdict(self.options), "labels": self.labels,
             "reference": self.reference, "allow_disconnected": self.allow_disconnected}
        if self.preset is not None:           # absent otherwise: earlier runs keep their key
            d["preset"] = self.preset
        if self.read:                         # likewise
            d["read"] = [list(kv) for kv in self.read]
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "RunSpec":
        d = check_keys(cls, d, "run spec")
        if d.get("outliers") is not None:
            d["outliers"] = OutlierSpec.from_dict(d["outliers"])
        if "method" in d:
            d["method"] = MethodSpec.from_dict(d["method"])
        if "options" in d:
            d["options"] = SolveOptions(**d["options"])
        return cls(**d)

    @property
    def hash(self) -> str:
        return spec_hash(self.to_dict())


@dataclasses.dataclass(frozen=True)
class RunOutcome:
    """What :func:`rbench.api.run` returns: the ``record`` (what stores and reports keep)
    and, for writing files, the solved ``graph``, the adapter's ``result`` (None if the
    back-end raised) and the ``reference`` poses the metrics used (None without one)."""

    record: RunRecord
    graph: Any
    result: SolveResult | None = None
    reference: np.ndarray | None = None


def build_instance(spec: RunSpec) -> instance_mod.Instance:
    return instance_mod.build(spec.dataset, spec.outliers, spec.labels,
                              spec.allow_disconnected, dict(spec.read), optimum=clean_optimum)


def clean_optimum(graph) -> np.ndarray:
    """The clean graph's least-squares optimum X* (cached on disk by content hash): what
    outlier models with ``consistent_with = "clean-optimum"`` test their candidates against."""
    return reference_mod.l2_optimum(graph).poses


def execute(spec: RunSpec, adapter: Adapter, inst: instance_mod.Instance,
            ref: reference_mod.Reference, t0: float | None = None,
            started: str | None = None, init=None, progress=None) -> RunOutcome:
    """Solve a built instance and measure it (:func:`rbench.api.run` after validation).
    ``init``: the run's initial guess when the caller has computed it already
    (:func:`initial_guess_for`; a sweep does, once per instance and strategy).
    ``progress(stage)``: told each step as it starts (None: nothing); its ``detail(text)``,
    if it has one, where a solve's outer loop stands after each inner solve."""
    say = progress or (lambda stage: None)
    t0 = time.perf_counter() if t0 is None else t0
    started = started or utc_now()
    base = _base_fields(spec, inst, ref, started)
    if init is None and spec.options.initial != "file":
        say(f"initial guess {spec.options.initial}")
    graph, init_fields = start(inst, spec.options.initial, ref.poses, init)
    method, guard = spec.method, {}
    p = presets.PRESETS.get(spec.preset) if spec.preset else None
    guarded = p is not None and p.fallback is not None

    def file_start():
        return start(inst, "file", ref.poses)

    if guarded:
        graph, init_fields, method, guard = guard_mod.start_guard(
            spec, p, graph, init_fields, inst.graph, file_start)
    base.update(init_fields)
    options = own = dataclasses.replace(spec.options, initial="file")
    if method is not spec.method:               # the fallback: its own back-end options
        options = driver.rebase(adapter, own, spec.method, method)
    try:
        say(f"solving {method.label} on {adapter.name}"
            + (" (the guard kept the file's start)" if "fallback" in guard else ""))
        result = driver.solve(adapter, graph, method, options,
                              getattr(progress, "detail", None))
        if guarded:
            first = guard_mod.Branch("fallback" if "fallback" in guard else "preset",
                                     method, graph, result, init_fields)
            kept = guard_mod.answer_guard(spec, p, adapter, own, first, file_start,
                                          guard, getattr(progress, "detail", None), say)
            graph, result, method = kept.graph, kept.result, kept.method
            base.update(kept.init_fields)
        say("measuring")
        pre = result.prefilter
        if pre is not None:
            base.update(prefilter_time_s=pre.time_s, prefilter_rejected=pre.rejected)
    except RbenchError:
        raise                                   # the user's request, not the back-end
    except Exception as exc:  # a crashed back-end is a failed run, not a crashed sweep
        rec = RunRecord(**base, status=Status.FAILED.value,
                        message=f"{type(exc).__name__}: {exc}",
                        total_time_s=time.perf_counter() - t0)
        return RunOutcome(rec, graph, None, ref.poses)
    fields = dict(base, status=result.status.value, message=result.message,
                  iterations=int(result.iterations), solver_time_s=float(result.solver_time_s),
                  cost=float(result.cost))
    fields.update(measure(graph, result, ref.poses, inst.labelled))
    fields.update(objective_fields(graph, method, result.poses, inst, ref))
    fields["extra"] = {k: v for k, v in {**result.extra, **guard}.items()
                       if isinstance(v, (int, float, str, bool, type(None)))}
    fields["total_time_s"] = time.perf_counter() - t0
    return RunOutcome(RunRecord(**fields), graph, result, ref.poses)


def objective_fields(graph, method: MethodSpec, poses, inst, ref) -> dict[str, Any]:
    """The objective diagnostic (record fields ``objective_answer``,
    ``objective_reference``): :func:`objective` at the answer and at the clean optimum X*
    (the reference when it is that optimum, else the clean graph's, cached on disk); empty
    when the method has no such objective or there is no clean graph."""
    at_answer = objective(graph, method, poses)
    if at_answer is None or inst.clean is None:
        return {}
    star = ref.poses if ref.quality.kind == "clean-l2-optimum" and ref.poses is not None \
        else clean_optimum(inst.clean)
    if star.shape != np.asarray(poses).shape:
        return {"objective_answer": at_answer}
    return {"objective_answer": at_answer, "objective_reference": objective(graph, method, star)}


def initial_guess_for(inst: instance_mod.Instance, init: str):
    """The initial guess ``init`` (:mod:`rbench.init.strategies`) of an instance's graph, an
    :class:`~rbench.init.strategies.InitResult`: what :func:`execute` starts from."""
    from rbench.init.strategies import initial_poses

    return initial_poses(inst.graph, init, inst.labelled)


def start(inst: instance_mod.Instance, init: str, ref_poses,
          got=None) -> tuple[Any, dict[str, Any]]:
    """The instance's graph with its poses set to the initial guess ``init``
    (:func:`initial_guess_for`, computed once for every adapter, or given as ``got``), and
    the record fields that describe the start: the strategy's time, the initial ATE
    against the run's reference (None without one) and the fractions of true loop
    closures and injected outliers outside the χ²(0.99) gate there (None without
    labels)."""
    from rbench.init.strategies import InitSpec, gate_fractions

    if got is None:
        got = initial_guess_for(inst, init)
    elif got.spec.label != InitSpec.parse(init).label:
        raise ValueError(f"initial guess {got.spec.label!r} given for a run from {init!r}")
    graph = inst.graph if got.spec.strategy == "file" else inst.graph.replace(poses=got.poses)
    gates = gate_fractions(graph, got.poses, inst.labelled)
    fields = {"init_time_s": got.time_s,
              "init_true_loops_over_gate": gates["true_loops_over_gate"],
              "init_outliers_over_gate": gates["outliers_over_gate"]}
    if ref_poses is not None:
        e = metrics.ate(graph.dim, got.poses, ref_poses)
        fields.update(init_ate_trans_m=e.trans_rmse_m, init_ate_rot_deg=e.rot_rmse_deg)
    return graph, fields


def measure(graph, result: SolveResult, ref_poses, labelled: bool) -> dict[str, Any]:
    """ATE/RPE against ``ref_poses`` (None: no reference) and outlier detection from the
    final weights (None without labels or without weights), as record fields."""
    out: dict[str, Any] = {}
    if ref_poses is not None:
        e = metrics.ate(graph.dim, result.poses, ref_poses)
        rp = metrics.rpe(graph.dim, result.poses, ref_poses)
        out.update(ate_trans_m=e.trans_rmse_m, ate_rot_deg=e.rot_rmse_deg,
                   ate_trans_max_m=e.trans_max_m, rpe_trans_m=rp.trans_rmse_m,
                   rpe_rot_deg=rp.rot_rmse_deg)
    if labelled and result.weights is not None:
        d = metrics.detection(graph.is_outlier, result.weights, mask=graph.loop_mask)
        out.update(precision=d.precision, recall=d.recall, f1=d.f1, tp=d.tp, fp=d.fp,
                   fn=d.fn, tn=d.tn)
    return out


def _base_fields(spec: RunSpec, inst, ref: reference_mod.Reference, started: str) -> dict:
    g, q = inst.graph, ref.quality
    warnings = []
    if q.ok is False:
        warnings.append(f"reference not sound: {q.note}")
    env = environment()
    return dict(
        spec=spec.to_dict(), spec_hash=spec.hash, dataset=spec.dataset, graph_name=g.name,
        source_dataset=inst.source_dataset, graph_hash=g.content_hash(),
        clean_graph_hash=None if inst.clean is None else inst.clean.content_hash(),
        dim=g.dim, poses=g.n_poses, edges=g.n_edges, loop_closures=g.n_loops,
        outliers=g.n_outliers if inst.labelled else None, labels=inst.labels,
        init=spec.options.initial, method=spec.label, adapter=spec.adapter,
        reference=q.kind, reference_source=q.source, reference_ok=q.ok,
        reference_status=q.status, reference_iterations=q.iterations,
        reference_gtsam_cost_rel=q.gtsam_cost_rel,
        reference_gtsam_max_pose_diff=q.gtsam_max_pose_diff, started_at_utc=started,
        warnings=tuple(warnings), **env)


def utc_now() -> str:
    """Now, as the records' ``started_at_utc`` write it."""
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")


def stub_record(spec: RunSpec, inst, ref, status: str, message: str) -> RunRecord:
    """The record of a run that was not solved (``status`` e.g. :data:`UNSUPPORTED`,
    :data:`UNAVAILABLE`, a sweep's failed or timed-out child), with its ``message``."""
    return RunRecord(**_base_fields(spec, inst, ref, utc_now()), status=status, message=message)


# ------------------------------------------------------------------------------ outputs
def artifacts(outcome: RunOutcome, full: bool = True) -> dict[str, str]:
    """A run's files as ``{file name: text}``: ``record.json``; when the solve returned
    poses, ``trajectory.tum`` (TUM, timestamp = vertex id), ``weights.csv`` (one row per
    edge: index, vertex ids, kind, ground-truth outlier flag (empty without labels), final
    weight or empty), ``iterations.csv`` (the solver's iteration log) and, with ``full``,
    ``trajectory.g2o`` (the solved graph with the optimized poses) and ``reference.tum``
    (for evo: ``evo_ape tum reference.tum trajectory.tum -a``).  Sweeps store the short
    set: the instance and its reference are the same for every run on it, and writing
    them per run costs more than a small solve."""
    import csv
    import io as _io

    from rbench.graph.io import trajectory, writer

    files = {"record.json": json.dumps(outcome.record.to_dict(), indent=1) + "\n"}
    g, res = outcome.graph, outcome.result
    if res is None:
        return files
    if full:
        files["trajectory.g2o"] = writer.dumps(g.replace(poses=np.asarray(res.poses, float)))
    files["trajectory.tum"] = trajectory.dumps_tum(g.dim, res.poses, g.ids)
    if full and outcome.reference is not None:
        files["reference.tum"] = trajectory.dumps_tum(g.dim, outcome.reference, g.ids)
    names = {k.value: k.name.lower() for k in EdgeKind}
    kinds = [names[k] for k in g.kind.tolist()]
    weights = [""] * g.n_edges if res.weights is None else \
        list(map(repr, np.asarray(res.weights, float).tolist()))
    labels = g.is_outlier.astype(int).tolist() if outcome.record.outliers is not None \
        else [""] * g.n_edges
    buf = _io.StringIO(newline="")
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["edge", "from_id", "to_id", "kind", "is_outlier", "weight"])
    w.writerows(zip(range(g.n_edges), g.ids[g.edge_i].tolist(), g.ids[g.edge_j].tolist(),
                    kinds, labels, weights))
    files["weights.csv"] = buf.getvalue()
    if res.log:
        buf = _io.StringIO(newline="")
        w = csv.writer(buf, lineterminator="\n")
        names = [f.name for f in dataclasses.fields(res.log[0])]
        w.writerow(names)
        w.writerows([repr(getattr(r, n)) if isinstance(getattr(r, n), float) else
                     getattr(r, n) for n in names] for r in res.log)
        files["iterations.csv"] = buf.getvalue()
    return files


def write_outputs(outcome: RunOutcome, directory) -> dict[str, str]:
    """Write :func:`artifacts` into ``directory`` (created; each file replaced atomically,
    :mod:`rbench.output`); returns ``{name: path}`` with names ``record``,
    ``trajectory_g2o``, ``trajectory_tum``, ``reference_tum``, ``weights``,
    ``iterations``."""
    from rbench.output import atomic_write, check_folder, check_target

    out = check_folder(directory)
    files = artifacts(outcome)
    for fname in files:                   # refuse before writing any
        check_target(out / fname)
    return {_OUTPUT_NAMES[fname]: str(atomic_write(out / fname, text))
            for fname, text in files.items()}


_OUTPUT_NAMES = {"record.json": "record", "trajectory.g2o": "trajectory_g2o",
                 "trajectory.tum": "trajectory_tum", "reference.tum": "reference_tum",
                 "weights.csv": "weights", "iterations.csv": "iterations"}

"""The one door to rbench: every command, sweep and benchmark goes through here.

* :func:`run` -- a :class:`RunSpec` to a :class:`~rbench.record.RunRecord`: validate the
  spec (user errors raise :class:`~rbench.errors.ConfigError` before any solve), build the
  instance (:mod:`rbench.instance`), resolve its reference (:mod:`rbench.reference`),
  solve with one adapter, measure.  A back-end that crashes is a ``failed`` record, never
  an exception.
* :func:`crosscheck` -- the same instance through every back-end against the NumPy engine.
* :func:`inject_to_file` -- a corrupted graph and its labels sidecar on disk.
* :func:`methods_matrix` -- which method runs on which adapter, and why not.
* :func:`check` -- a small fixed sweep against a committed baseline (:mod:`rbench.check`).
"""
from __future__ import annotations

import dataclasses
import datetime
import json
import re
import time
from pathlib import Path
from typing import Any

import numpy as np

from . import instance as instance_mod
from . import metrics
from . import reference as reference_mod
from .adapter import Adapter, SolveOptions, SolveResult, Status, discover, get_adapter
from .errors import ConfigError, RbenchError, check_keys
from .methods import MethodSpec
from .model import EdgeKind
from .outliers import OutlierSpec, inject
from .record import RunRecord, environment, spec_hash

DEFAULT_DATASET = "manhattan2d-1k"
UNSUPPORTED, UNAVAILABLE = "unsupported", "unavailable"


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """Everything that defines one run; its canonical JSON (:meth:`to_dict`) is its
    identity (:attr:`hash`).

    ``labels``: a labels file for a file dataset (:func:`rbench.instance.read_labels`).
    ``reference``: ``auto``, ``ground-truth``, ``clean-l2-optimum``,
    ``l2-optimum-of-input``, ``none`` or a file (:mod:`rbench.reference`).
    ``allow_disconnected``: solve graphs whose poses are not all tied to the gauge."""

    dataset: str = DEFAULT_DATASET
    outliers: OutlierSpec | None = None
    method: MethodSpec = dataclasses.field(default_factory=MethodSpec)
    adapter: str = "numpy"
    options: SolveOptions = dataclasses.field(default_factory=SolveOptions)
    labels: str | None = None
    reference: str = "auto"
    allow_disconnected: bool = False

    def to_dict(self) -> dict[str, Any]:
        return {"dataset": self.dataset,
                "outliers": None if self.outliers is None else self.outliers.to_dict(),
                "method": self.method.to_dict(), "adapter": self.adapter,
                "options": dataclasses.asdict(self.options), "labels": self.labels,
                "reference": self.reference, "allow_disconnected": self.allow_disconnected}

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
    """What :func:`run` returns: the ``record`` (what stores and reports keep) and, for
    writing files, the solved ``graph``, the adapter's ``result`` (None if the back-end
    raised) and the ``reference`` poses the metrics used (None without a reference)."""

    record: RunRecord
    graph: Any
    result: SolveResult | None = None
    reference: np.ndarray | None = None


# ------------------------------------------------------------------------------ run
def validate(spec: RunSpec) -> Adapter:
    """Check what can be checked without the instance; return the adapter.  Raises
    ConfigError (unknown or unavailable adapter, a method it does not support)."""
    adapter = get_adapter(spec.adapter)
    ok = adapter.supports(spec.method.inner)
    if ok is not True:
        raise ConfigError(f"{spec.method.label} is not supported by the {spec.adapter} "
                          f"adapter: {ok}")
    if spec.reference not in reference_mod.KINDS and not Path(spec.reference).is_file():
        raise ConfigError(f"--reference {spec.reference}: neither a file nor one of "
                          f"{', '.join(reference_mod.KINDS)}")
    return adapter


def build_instance(spec: RunSpec) -> instance_mod.Instance:
    return instance_mod.build(spec.dataset, spec.outliers, spec.labels,
                              spec.allow_disconnected)


def run(spec: RunSpec, threads: int = 1) -> RunOutcome:
    """Execute ``spec`` (module doc) with ``threads`` BLAS / OpenMP threads (default 1,
    as every sweep run: a run's numbers then do not depend on the machine's cores, and
    the same instance gives the same numbers through every door)."""
    from threadpoolctl import threadpool_limits

    t0, started = time.perf_counter(), _now()
    adapter = validate(spec)
    inst = build_instance(spec)
    spec.method.make_kernel(inst.graph.tangent_dim)        # kernel parameters complete?
    ref = reference_mod.resolve(spec.reference, inst.graph, inst.clean, inst.source_dataset)
    with threadpool_limits(limits=threads):
        out = execute(spec, adapter, inst, ref, t0, started)
    rec = out.record.replace(blas_threads=threads)
    return dataclasses.replace(out, record=rec)


def execute(spec: RunSpec, adapter: Adapter, inst: instance_mod.Instance,
            ref: reference_mod.Reference, t0: float | None = None,
            started: str | None = None, init=None) -> RunOutcome:
    """Solve a built instance and measure it (:func:`run` after validation).  ``init``:
    the run's initial guess when the caller has computed it already
    (:func:`initial_guess_for`; a sweep does, once per instance and strategy)."""
    t0 = time.perf_counter() if t0 is None else t0
    started = started or _now()
    base = _base_fields(spec, inst, ref, started)
    graph, init_fields = start(inst, spec.options.initial, ref.poses, init)
    base.update(init_fields)
    try:
        solved, pre = _prefilter(graph, spec.method)
        if pre is not None:
            base.update(prefilter_time_s=pre.time_s, prefilter_rejected=pre.rejected)
        result = adapter.solve(solved, spec.method.inner,
                               dataclasses.replace(spec.options, initial="file"))
        if pre is not None:
            result = _full_weights(result, pre)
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
    fields["extra"] = {k: v for k, v in result.extra.items()
                       if isinstance(v, (int, float, str, bool, type(None)))}
    fields["total_time_s"] = time.perf_counter() - t0
    return RunOutcome(RunRecord(**fields), graph, result, ref.poses)


def initial_guess_for(inst: instance_mod.Instance, init: str):
    """The initial guess ``init`` (:mod:`rbench.initial_guess`) of an instance's graph, an
    :class:`~rbench.initial_guess.InitResult`: what :func:`execute` starts from."""
    from .initial_guess import initial_poses

    return initial_poses(inst.graph, init, inst.labelled)


def start(inst: instance_mod.Instance, init: str, ref_poses,
          got=None) -> tuple[Any, dict[str, Any]]:
    """The instance's graph with its poses set to the initial guess ``init``
    (:func:`initial_guess_for`, computed once for every adapter, or given as ``got``), and
    the record fields that describe the start: the strategy's time, the initial ATE
    against the run's reference (None without one) and the fractions of true loop
    closures and injected outliers outside the χ²(0.99) gate there (None without
    labels)."""
    from .initial_guess import InitSpec, gate_fractions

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
        fields.update(initial_ate_trans_m=e.trans_rmse_m, initial_ate_rot_deg=e.rot_rmse_deg)
    return graph, fields


def difficulty(dataset: str, init: str = "file", outliers: OutlierSpec | None = None,
               reference: str = "auto", read: dict | None = None) -> dict[str, Any]:
    """How hard ``dataset`` (+ ``outliers``) is from the initial guess ``init``: the
    :func:`start` fields (initial ATE, gate fractions, the guess's time) plus ``init``
    (canonical label) and the reference kind the ATE used (``rbench datasets info``)."""
    from .initial_guess import InitSpec

    inst = instance_mod.build(dataset, outliers, None, True, read)
    ref = reference_mod.resolve(reference, inst.graph, inst.clean, inst.source_dataset)
    label = InitSpec.parse(init).label
    _, fields = start(inst, label, ref.poses)
    return {"init": label, "reference": ref.quality.kind, "gate_prob": 0.99, **fields}


def _prefilter(graph, method: MethodSpec):
    """``(graph the adapter solves, PcmResult or None)``: PCM's kept edges for a
    ``pcm+`` method (:mod:`rbench.pcm`), else the graph itself."""
    if method.prefilter is None:
        return graph, None
    from . import pcm

    pre = pcm.run(graph, method.pcm_params())
    return pcm.drop_rejected(graph, pre.keep), pre


def _full_weights(result: SolveResult, pre) -> SolveResult:
    """Weights over the whole graph: 0 for the loop closures PCM rejected, the inner
    method's (1 when it reports none, as plain least squares) for the rest; PCM's counts
    and step times in ``extra``."""
    w = np.zeros(pre.keep.size)
    w[pre.keep] = 1.0 if result.weights is None else result.weights
    return dataclasses.replace(result, weights=w, extra={**result.extra, **pre.summary()})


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
        initial_guess=spec.options.initial, method=spec.method.label, adapter=spec.adapter,
        reference=q.kind, reference_source=q.source, reference_ok=q.ok,
        reference_status=q.status, reference_iterations=q.iterations,
        reference_gtsam_cost_rel=q.gtsam_cost_rel,
        reference_gtsam_max_pose_diff=q.gtsam_max_pose_diff, started_at_utc=started,
        warnings=tuple(warnings), **env)


def _now() -> str:
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")


def reference(clean, cache: bool = True):
    """Reference of a clean graph: its ground truth, else its L2 optimum
    (:mod:`rbench.reference`).  Returns ``(poses, kind)``."""
    r = reference_mod.resolve("auto", clean, clean, clean.name, cache)
    return r.poses, r.quality.kind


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

    from .io import trajectory, writer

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
    from .output import atomic_write, check_folder, check_target

    out = check_folder(directory)
    files = artifacts(outcome)
    for fname in files:                   # refuse before writing any
        check_target(out / fname)
    return {_OUTPUT_NAMES[fname]: str(atomic_write(out / fname, text))
            for fname, text in files.items()}


_OUTPUT_NAMES = {"record.json": "record", "trajectory.g2o": "trajectory_g2o",
                 "trajectory.tum": "trajectory_tum", "reference.tum": "reference_tum",
                 "weights.csv": "weights", "iterations.csv": "iterations"}


# ------------------------------------------------------------------------------ inject
def inject_to_file(dataset: str, spec: OutlierSpec, output, read: dict | None = None) -> dict:
    """Write ``dataset`` with ``spec``'s outliers to ``output`` (g2o or TORO, outliers
    marked ``# rbench:outlier``) and the labels sidecar ``OUTPUT.json``; returns the
    sidecar's content.  The sidecar names the source dataset and its content hash, so
    ``rbench run --dataset OUTPUT`` finds the same ground truth and reference as the
    in-memory instance (:mod:`rbench.instance`)."""
    from . import __version__, io, registry
    from .output import atomic_output, atomic_write, check_target

    output = check_target(output)
    sidecar = check_target(output.with_name(output.name + ".json"))
    fmt = io.format_for_path(output)
    g = registry.load_dataset(dataset, **(read or {}))
    out = inject(g, spec)
    with atomic_output(output) as tmp:
        io.write(out, tmp, fmt)
    labels = {
        "rbench": __version__, "dataset": dataset, "source_sha256": g.meta.get("sha256"),
        "graph_hash": g.content_hash(ground_truth=False), "spec": spec.to_dict(),
        "reference": out.meta.get("outliers", {}).get("reference"),
        "n_edges": out.n_edges, "n_outliers": out.n_outliers,
        "n_original_loops": g.n_loops,
        "outlier_columns": ["edge", "id_i", "id_j"],
        "outliers": [[int(k), int(out.ids[out.edge_i[k]]), int(out.ids[out.edge_j[k]])]
                     for k in out.is_outlier.nonzero()[0]],
    }
    text = json.dumps(labels, indent=1, sort_keys=True)
    # one outlier per line keeps the sidecar short and diff-able
    text = re.sub(r"\[\n\s+(\d+),\n\s+(\d+),\n\s+(\d+)\n\s+\]", r"[\1, \2, \3]", text)
    atomic_write(sidecar, text + "\n")
    return labels


# ------------------------------------------------------------------------------ methods
def methods_matrix() -> dict[str, dict[str, str]]:
    """``{method: {adapter: "yes" | "no: <reason>"}}`` over every discovered adapter."""
    from .methods import method_matrix

    table: dict[str, dict[str, str]] = {}
    for a, la in discover().items():
        av = la.obj.available() if la.obj is not None else None
        for n, m in method_matrix(prefilters=True).items():
            if la.obj is None:
                cell = f"no: {la.error}"
            elif not av.ok:
                cell = f"no: {av.reason}"
            else:
                ok = la.obj.supports(m.inner)
                cell = "yes" if ok is True else f"no: {ok}"
            table.setdefault(n, {})[a] = cell
    return table


# ------------------------------------------------------------------------------ check
def check(config: str = "ci", baseline="results/baseline.json", update: bool = False,
          jobs: int | None = None, store=None, progress=None):
    """``rbench check``: run the check config's sweep (repeats in fresh stores, or in
    ``store``), compare with ``baseline`` (or rewrite it with ``update``); returns a
    :class:`rbench.check.CheckResult` (its ``exit_status``, findings, renderers in
    :mod:`rbench.check`).  A missing baseline without ``update`` is a ConfigError."""
    from .check import run_check

    return run_check(config, baseline, update, jobs, store, progress)


# ------------------------------------------------------------------------------ crosscheck
@dataclasses.dataclass(frozen=True)
class CrosscheckRow:
    """One back-end's run (``record``) and how far it lands from the NumPy engine run in
    the same library's residual convention (``baseline``; see :mod:`rbench.crosscheck`)."""

    record: RunRecord
    residual: str
    baseline: str | None = None
    dpose_m: float | None = None
    drot_deg: float | None = None
    dpose_m_log: float | None = None
    drot_deg_log: float | None = None
    ate_between_m: float | None = None
    cost_rel: float | None = None
    inliers_differ: int | None = None
    poses: np.ndarray | None = dataclasses.field(default=None, repr=False)

    def to_dict(self) -> dict[str, Any]:
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
             if f.name not in ("record", "poses")}
        return {"record": self.record.to_dict(), **d}


CROSSCHECK_OPTIONS = SolveOptions(rel_cost_tol=1e-12, max_iterations=500)
"""Tight: g2o's LM at 1e-10 stops 6.6e-6 m short of the 3D optimum along a flat direction."""


def crosscheck(dataset: str, outliers: OutlierSpec | None, methods, adapters=None,
               gnc_schedule: str = "gtsam", options: SolveOptions | None = None,
               with_poses: bool = False) -> list[CrosscheckRow]:
    """The same instance, the same methods, every back-end (``adapters``, default every
    available one), each compared with the NumPy engine in its residual convention.
    ``l2`` runs on the clean graph, other methods on the corrupted instance.  GNC runs
    ``gnc_schedule`` everywhere (GTSAM's ``GncLMOptimizer`` has only its own)."""
    from .crosscheck import adapter_residual

    options = options or CROSSCHECK_OPTIONS
    found = discover()
    names = list(adapters) if adapters is not None else \
        [n for n, la in found.items() if la.obj is not None and la.obj.available().ok]
    clean_spec = RunSpec(dataset=dataset, options=options)
    clean_inst = build_instance(clean_spec)
    corrupted_inst = build_instance(dataclasses.replace(clean_spec, outliers=outliers)) \
        if outliers is not None else clean_inst
    ref = reference_mod.resolve("auto", clean_inst.graph, clean_inst.clean,
                                clean_inst.source_dataset)
    numpy = get_adapter("numpy")
    rows: list[CrosscheckRow] = []
    for mname in methods:
        method = MethodSpec.parse(mname)
        if method.strategy == "gnc":
            method = dataclasses.replace(method, gnc_schedule=gnc_schedule)
        is_l2 = method.kernel == "l2" and method.strategy == "irls"
        inst = clean_inst if is_l2 else corrupted_inst
        spec0 = RunSpec(dataset=dataset, outliers=None if is_l2 else outliers, method=method,
                        options=options)
        baselines: dict[str, RunOutcome] = {}

        def baseline(conv: str) -> RunOutcome:
            if conv not in baselines:
                s = dataclasses.replace(spec0, adapter="numpy",
                                        options=dataclasses.replace(options, residual=conv))
                baselines[conv] = execute(s, numpy, inst, ref)
                rows.append(_xrow(baselines[conv], conv, f"numpy ({conv})", None, None,
                                  with_poses))
            return baselines[conv]

        baseline("log")
        for a in names:
            if a == "numpy":
                continue
            s = dataclasses.replace(spec0, adapter=a)
            la = found.get(a)
            if la is None or la.obj is None or not la.obj.available().ok:
                why = "not installed" if la is None else (la.error or la.obj.available().reason)
                rows.append(CrosscheckRow(_stub_record(s, inst, ref, UNAVAILABLE, why), "-"))
                continue
            ok = la.obj.supports(method)
            if ok is not True:
                rows.append(CrosscheckRow(_stub_record(s, inst, ref, UNSUPPORTED, str(ok)), "-"))
                continue
            conv = adapter_residual(la.obj)
            base = baseline(conv)
            s = dataclasses.replace(s, options=dataclasses.replace(options, residual=conv))
            out = execute(s, la.obj, inst, ref)
            rows.append(_xrow(out, conv, f"numpy ({conv})", base, baselines["log"], with_poses))
    return rows


def _xrow(out: RunOutcome, conv, label, base, base_log, with_poses) -> CrosscheckRow:
    from .crosscheck import compare

    nums = {} if out.result is None or base is None else \
        compare(out.graph, out.result, base.result, base_log.result)
    return CrosscheckRow(out.record, conv, label if base is not None else None, **nums,
                         poses=out.result.poses if with_poses and out.result else None)


def _stub_record(spec: RunSpec, inst, ref, status: str, message: str) -> RunRecord:
    return RunRecord(**_base_fields(spec, inst, ref, _now()), status=status, message=message)

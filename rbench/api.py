"""The one door to rbench: every command, sweep and benchmark goes through here.

* :func:`run` -- a :class:`RunSpec` to a :class:`~rbench.run.record.RunRecord`: validate the
  spec (user errors raise :class:`~rbench.errors.ConfigError` before any solve), build the
  instance (:mod:`rbench.graph.instance`), resolve its reference (:mod:`rbench.run.reference`),
  solve with one adapter, measure.  A back-end that crashes is a ``failed`` record, never
  an exception.
* :func:`crosscheck` -- the same instance through every back-end against the NumPy engine.
* :func:`inject_to_file` -- a corrupted graph and its labels sidecar on disk.
* :func:`methods_matrix` -- which method runs on which adapter, and why not.
* :func:`check` -- a small fixed sweep against a committed baseline (:mod:`rbench.check`).
* datasets and graphs (:func:`datasets`, :func:`dataset_info`, :func:`load_graph`,
  :func:`write_graph`, ...), :func:`thresholds`, sweeps (:func:`load_sweep`, :func:`sweep`),
  the result store (:func:`open_store`) and reports (:func:`report`): each delegates to the
  layer that owns it, so that the CLI and the benchmarks need no other rbench module.

One run's pieces -- :class:`RunSpec`, :func:`execute`, :func:`artifacts`, ... -- live a layer
below, in :mod:`rbench.run.spec`, so that the sweep runner, the report and the check, which this
door calls, can use them; they are handed on here.
"""
from __future__ import annotations

import dataclasses
import json
import re
import time
from pathlib import Path
from typing import Any

import numpy as np

from rbench.graph import instance as instance_mod
from rbench.run import presets
from rbench.run import reference as reference_mod
from rbench.run.presets import PRESETS
from rbench.run.hints import START_GATE_SHARE, start_hint
from rbench.solve.interface import Adapter, SolveOptions, discover, get_adapter
from rbench.errors import ConfigError
from rbench.robust.methods import MethodSpec
from rbench.graph.outliers import OutlierSpec, inject
from rbench.run.record import OBJECTIVE_VERDICTS, OLD_NAMES, RunRecord, objective_verdict
# one run's pieces (rbench.run.spec), handed on: ``from rbench.api import RunSpec`` and the rest
from rbench.run.spec import (DEFAULT_DATASET, clean_optimum, UNAVAILABLE, UNSUPPORTED, RunOutcome, RunSpec, artifacts, build_instance, execute, initial_guess_for, measure, start, stub_record, utc_now, write_outputs)
# names the CLI and the benchmarks use, handed on so that nothing above this door imports the
# layers below it (tests/test_layers.py)
from rbench.graph.outliers import MEASUREMENTS as OUTLIER_MEASUREMENTS, MODELS as OUTLIER_MODELS
from rbench.graph.outliers import OUTLIER_PRESETS, outlier_spec
from rbench.robust.kernels import KERNELS
from rbench.robust.methods import GNC_MU0, GNC_SCHEDULES
from rbench.run.record import OK_STATUSES, outlier_ratio, outlier_text, ratio_text
# ... and the pieces benchmark scripts time or compare on their own (benchmarks/*.py)
from rbench.graph.io.parametrization import to_tangent
from rbench.graph.metrics import ate, detection
from rbench.graph.registry import data_path_dirs
from rbench.init.strategies import gate_fractions, initial_poses
from rbench.numerics.linsolve import SPDSolver
from rbench.robust.adaptive import DEFAULT_C as ADAPTIVE_DEFAULT_C
from rbench.robust.mapping import map_gnc, map_kernel
from rbench.robust.pcm import DEFAULT_PAIR_PROB as PCM_DEFAULT_PAIR_PROB
from rbench.robust.pcm import PcmParams, clique_exact, clique_heuristic, drop_rejected
from rbench.robust.pcm import consistency as pcm_consistency
from rbench.robust.switchable import switch_parameters
from rbench.run.objective import Fit, known_inlier_fit as _known_inlier_fit
from rbench.run.objective import objective as method_objective


# ------------------------------------------------------------------------------ run
def validate(spec: RunSpec) -> Adapter:
    """Check what can be checked without the instance; return the adapter.  Raises
    ConfigError (unknown or unavailable adapter, a method it does not support)."""
    from rbench.solve import driver

    unused = driver.unused_field(spec.method.inner)     # no adapter would read it
    if unused:
        raise ConfigError(unused)
    adapter = get_adapter(spec.adapter)
    ok = adapter.supports(spec.method.inner, spec.options)
    if ok is True:
        ok = presets.refusal(spec.preset, adapter) or True
    if ok is not True:
        raise ConfigError(f"{spec.label} is not supported by the {spec.adapter} "
                          f"adapter: {ok}")
    if spec.reference not in reference_mod.KINDS and not Path(spec.reference).is_file():
        raise ConfigError(f"--reference {spec.reference}: neither a file nor one of "
                          f"{', '.join(reference_mod.KINDS)}")
    return adapter


def preset(name: str, init: str | None = None):
    """The :class:`rbench.run.presets.Preset` called ``name`` (None: ``name`` is no
    preset), checked against an explicitly given ``init`` (a different one: ConfigError).
    A run of it: ``RunSpec(method=MethodSpec.parse(p.method), options=SolveOptions(
    initial=p.init), preset=p.name)``."""
    return presets.expand(name, init)


def resolved(spec: RunSpec, adapter: Adapter | None = None) -> RunSpec:
    """``spec`` with the options its adapter decides (``step_tol``, ``residual``,
    ``linear_solver`` left unset) filled in as the adapter runs them
    (:func:`rbench.solve.driver.resolve`): the spec a record stores and a store keys,
    so that it says what ran.  Raises ConfigError for an option the adapter cannot
    honour."""
    from rbench.solve import driver

    adapter = adapter or get_adapter(spec.adapter)
    return dataclasses.replace(spec, options=driver.resolve(adapter, spec.method, spec.options))


def reader_options(read: dict | None) -> dict:
    """The reader options of ``read`` that were given (None values dropped): what a run's
    record states under ``extra.read`` and what :func:`rbench.graph.registry.load_dataset`
    is handed."""
    return {k: v for k, v in (read or {}).items() if v is not None}


def _instance(spec: RunSpec, read: dict | None = None) -> instance_mod.Instance:
    """:func:`build_instance` of ``spec``, its dataset read with the reader options ``read``
    (toro_dialect, skip_unknown, indefinite, equiv; None: the defaults)."""
    read = {**dict(spec.read), **reader_options(read)}
    if not read:
        return build_instance(spec)
    return instance_mod.build(spec.dataset, spec.outliers, spec.labels,
                              spec.allow_disconnected, read, optimum=clean_optimum)


def run(spec: RunSpec, threads: int = 1, read: dict | None = None,
        progress=None) -> RunOutcome:
    """Execute ``spec`` (module doc) with ``threads`` BLAS / OpenMP threads (default 1,
    as every sweep run: a run's numbers then do not depend on the machine's cores, and
    the same instance gives the same numbers through every door).  ``read``: the reader
    options the dataset is loaded with (``rbench run --skip-unknown``, ...); the record
    states those given under ``extra.read``.  ``progress(stage)``, if given, is told each
    step as it starts (loading, the reference, the initial guess, each solve)."""
    from threadpoolctl import threadpool_limits

    say = progress or (lambda stage: None)
    t0, started = time.perf_counter(), utc_now()
    adapter = validate(spec)
    spec = resolved(spec, adapter)
    say(f"loading {spec.dataset}" + ("" if spec.outliers is None else " and injecting outliers"))
    inst = _instance(spec, read)
    spec.method.make_kernel(inst.graph.tangent_dim)        # kernel parameters complete?
    say(f"reference ({spec.reference})")
    ref = reference_mod.resolve(spec.reference, inst.graph, inst.clean, inst.source_dataset)
    with threadpool_limits(limits=threads):
        out = execute(spec, adapter, inst, ref, t0, started, progress=progress)
    rec = out.record.replace(blas_threads=threads)
    if reader_options(read):
        rec = rec.replace(extra={**(rec.extra or {}), "read": reader_options(read)})
    return dataclasses.replace(out, record=rec)


def difficulty(dataset: str, init: str = "file", outliers: OutlierSpec | None = None,
               reference: str = "auto", read: dict | None = None) -> dict[str, Any]:
    """How hard ``dataset`` (+ ``outliers``) is from the initial guess ``init``: the
    :func:`start` fields (initial ATE, gate fractions, the guess's time) plus ``init``
    (canonical label) and the reference kind the ATE used (``rbench datasets info``)."""
    from rbench.init.strategies import InitSpec

    inst = instance_mod.build(dataset, outliers, None, True, read, optimum=clean_optimum)
    ref = reference_mod.resolve(reference, inst.graph, inst.clean, inst.source_dataset)
    label = InitSpec.parse(init).label
    _, fields = start(inst, label, ref.poses)
    old_names = {old: fields[new] for old, new in OLD_NAMES.items() if new in fields}
    # the renamed start fields under their old names too, for one release
    return {"init": label, "reference": ref.quality.kind, "gate_prob": 0.99, **fields,
            **old_names}


def resolve_reference(inst, kind: str = "auto"):
    """The :class:`~rbench.run.reference.Reference` a run of the built instance ``inst``
    measures ATE against under ``--reference kind`` (for :func:`execute`)."""
    return reference_mod.resolve(kind, inst.graph, inst.clean, inst.source_dataset)


def answer_fit(graph, poses, method: MethodSpec | str = "gnc-tls") -> Fit:
    """How ``poses`` fit ``graph``'s known inliers (odometry, priors) under ``method``'s
    robust mask, and the loop closures they keep (:class:`rbench.run.objective.Fit`):
    what a guarded preset's answer guard weighs."""
    m = MethodSpec.parse(method) if isinstance(method, str) else method
    return _known_inlier_fit(graph, m, poses)


def reference(clean, cache: bool = True):
    """Reference of a clean graph: its ground truth, else its L2 optimum
    (:mod:`rbench.run.reference`).  Returns ``(poses, kind)``."""
    r = reference_mod.resolve("auto", clean, clean, clean.name, cache)
    return r.poses, r.quality.kind


# ------------------------------------------------------------------------------ inject
def inject_to_file(dataset: str, spec: OutlierSpec, output, read: dict | None = None) -> dict:
    """Write ``dataset`` with ``spec``'s outliers to ``output`` (g2o or TORO, outliers
    marked ``# rbench:outlier``) and the labels sidecar ``OUTPUT.json``; returns the
    sidecar's content.  The sidecar names the source dataset and its content hash, so
    ``rbench run --dataset OUTPUT`` finds the same ground truth and reference as the
    in-memory instance (:mod:`rbench.graph.instance`)."""
    from rbench import __version__
    from rbench.graph import io, registry
    from rbench.output import (all_or_nothing, atomic_output, atomic_write, check_target,
                               check_writable)

    output = check_writable(check_target(output))
    sidecar = check_target(output.with_name(output.name + ".json"))
    fmt = io.format_for_path(output)
    g = registry.load_dataset(dataset, **(read or {}))
    out = inject(g, spec, optimum=clean_optimum)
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
    # the graph replaces the old one only once its sidecar is written: both files or
    # neither (nor a folder made for them)
    with all_or_nothing(output.parent), atomic_output(output) as tmp:
        io.write(out, tmp, fmt)
        atomic_write(sidecar, text + "\n")
    return labels


# ------------------------------------------------------------------------------ methods
def methods_matrix() -> dict[str, dict[str, str]]:
    """``{method: {adapter: "native" | "outer-loop" | "no: <reason>"}}`` over every
    discovered adapter: how each runs the method (its library's own solve, or rbench's
    outer loop around the library's solve), or why it does not."""
    from rbench.robust.methods import method_matrix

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
                cell = la.obj.capabilities().support(m.inner.strategy).how if ok is True \
                    else f"no: {ok}"
            table.setdefault(n, {})[a] = cell
    return table


def methods_table() -> dict[str, Any]:
    """``rbench methods``: every method name with its reference algorithm and source
    (:func:`rbench.robust.methods.reference`) and how each adapter runs it
    (:func:`methods_matrix`), and the presets with their expansion."""
    from rbench.robust.methods import method_matrix, reference as method_reference

    specs = method_matrix(prefilters=True)
    out = {}
    for n, cells in methods_matrix().items():
        algo, src = method_reference(specs[n])
        out[n] = {"algorithm": algo, "source": src, "adapters": cells}
    return {"methods": out,
            "presets": {p.name: {"method": p.method, "init": p.init, "fallback": p.fallback,
                                 "about": p.about} for p in PRESETS.values()}}


# ------------------------------------------------------------------------------ check
def check(config: str = "ci", baseline="results/baseline.json", update: bool = False,
          jobs: int | None = None, store=None, progress=None):
    """``rbench check``: run the check config's sweep (repeats in fresh stores, or in
    ``store``), compare with ``baseline`` (or rewrite it with ``update``); returns a
    :class:`rbench.check.CheckResult` (its ``exit_status``, findings, renderers in
    :mod:`rbench.check`).  A missing baseline without ``update`` is a ConfigError."""
    from rbench.check import run_check

    return run_check(config, baseline, update, jobs, store, progress)


# ------------------------------------------------------------------------------ crosscheck
@dataclasses.dataclass(frozen=True)
class CrosscheckRow:
    """One back-end's run (``record``) and how far it lands from the NumPy engine run in
    the same library's residual convention (``baseline``; see :mod:`rbench.graph.crosscheck`)."""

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
    #: GNC's reference loop: its first (least-squares) solve's cost against the baseline's
    first_cost_rel: float | None = None
    #: why this run and its baseline disagree (:func:`rbench.graph.crosscheck.flag`:
    #: "cost", "inliers", "unfinished", "first-solve"; None: they agree or no baseline)
    flag: str | None = None
    base_cost: float | None = None
    base_status: str | None = None
    poses: np.ndarray | None = dataclasses.field(default=None, repr=False)

    def to_dict(self) -> dict[str, Any]:
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
             if f.name not in ("record", "poses")}
        return {"record": self.record.to_dict(), **d}

    def disagreement(self) -> str | None:
        """What :attr:`flag` found, in one line (None: nothing)."""
        from rbench.graph.crosscheck import flag_text

        if self.flag is None:
            return None
        return flag_text(self.record.method, self.record.adapter, self.baseline,
                         self.record.cost, self.base_cost, self.cost_rel, self.flag,
                         (self.record.status, self.base_status), self.first_cost_rel)


CROSSCHECK_OPTIONS = SolveOptions(rel_cost_tol=1e-12, max_iterations=500)
"""Tight: g2o's LM at 1e-10 stops 6.6e-6 m short of the 3D optimum along a flat direction."""


def crosscheck(dataset: str, outliers: OutlierSpec | None, methods, adapters=None,
               gnc_schedule: str | None = None, options: SolveOptions | None = None,
               with_poses: bool = False, read: dict | None = None) -> list[CrosscheckRow]:
    """The same instance, the same methods, every back-end (``adapters``, default every
    available one), each compared with the NumPy engine in its residual convention.
    ``l2`` runs on the clean graph, other methods on the corrupted instance.  A GNC
    method runs its own schedule everywhere (``gnc-tls``: the reference, GTSAM's);
    ``gnc_schedule`` given names the variant of every GNC method (``fast``: gnc-tls-fast,
    which GTSAM refuses).  ``read``: the reader options the dataset is loaded with."""
    from rbench.solve.driver import own_residual

    options = options or CROSSCHECK_OPTIONS
    found = discover()
    names = list(adapters) if adapters is not None else \
        [n for n, la in found.items() if la.obj is not None and la.obj.available().ok]
    clean_spec = RunSpec(dataset=dataset, options=options)
    clean_inst = _instance(clean_spec, read)
    corrupted_inst = _instance(dataclasses.replace(clean_spec, outliers=outliers), read) \
        if outliers is not None else clean_inst
    ref = reference_mod.resolve("auto", clean_inst.graph, clean_inst.clean,
                                clean_inst.source_dataset)
    numpy = get_adapter("numpy")
    rows: list[CrosscheckRow] = []
    for mname in methods:
        method = MethodSpec.parse(mname)
        if method.strategy == "gnc" and gnc_schedule is not None:
            method = MethodSpec.parse(mname, gnc_schedule=gnc_schedule)
        is_l2 = method.kernel == "l2" and method.strategy == "irls"
        inst = clean_inst if is_l2 else corrupted_inst
        spec0 = RunSpec(dataset=dataset, outliers=None if is_l2 else outliers, method=method,
                        options=options)
        baselines: dict[str, RunOutcome] = {}

        def baseline(conv: str) -> RunOutcome:
            if conv not in baselines:
                s = resolved(dataclasses.replace(
                    spec0, adapter="numpy", options=dataclasses.replace(options, residual=conv)),
                    numpy)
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
                rows.append(CrosscheckRow(stub_record(s, inst, ref, UNAVAILABLE, why), "-"))
                continue
            ok = la.obj.supports(method)
            if ok is not True:
                rows.append(CrosscheckRow(stub_record(s, inst, ref, UNSUPPORTED, str(ok)), "-"))
                continue
            conv = own_residual(la.obj)
            base = baseline(conv)
            s = resolved(dataclasses.replace(s, options=dataclasses.replace(options,
                                                                            residual=conv)),
                         la.obj)
            out = execute(s, la.obj, inst, ref)
            rows.append(_xrow(out, conv, f"numpy ({conv})", base, baselines["log"], with_poses))
    return rows


def _xrow(out: RunOutcome, conv, label, base, base_log, with_poses) -> CrosscheckRow:
    from rbench.graph.crosscheck import compare

    nums = {} if out.result is None or base is None or base.result is None else \
        {**compare(out.graph, out.result, base.result, base_log.result),
         "base_cost": base.result.cost, "base_status": base.record.status}
    return CrosscheckRow(out.record, conv, label if base is not None else None, **nums,
                         poses=out.result.poses if with_poses and out.result else None)


# ------------------------------------------------------------------------------ datasets
def datasets() -> list[dict[str, Any]]:
    """One row per registered dataset variant: name, dim, poses, edges, loops,
    ground_truth ("yes" / "no") and where its file is available here."""
    from rbench.graph import registry

    return [{"name": e.name, "dim": e.dim, "poses": e.poses, "edges": e.edges,
             "loops": e.loops, "ground_truth": "yes" if (e.ground_truth or e.synthetic) else "no",
             "available": registry.availability(e)} for e in registry.load_registry().values()]


def dataset_info(dataset: str, init: str = "file", outliers: OutlierSpec | None = None,
                 read: dict | None = None) -> dict[str, Any]:
    """``dataset``'s summary counts, its reader ``meta``, its :func:`difficulty` from
    ``init`` (+ ``outliers``) and, for a registry name, its ``origin`` and ``notes``."""
    from rbench.errors import RbenchError
    from rbench.graph import registry

    g = load_graph(dataset, read)
    info = g.summary()
    info["meta"] = g.meta
    info["difficulty"] = difficulty(dataset, init, outliers, read=read)
    try:
        e = registry.get_entry(dataset)
        info.update(origin=e.origin, notes=e.notes)
    except RbenchError:
        pass
    return info


def fetch_dataset(dataset: str, force: bool = False) -> list[Path]:
    """Download the registry entry ``dataset`` (and its ground truth) into the cache,
    verifying sha256; returns the files."""
    from rbench.graph import registry

    return registry.fetch_entry(registry.get_entry(dataset), force=force)


def load_graph(source: str, read: dict | None = None):
    """The :class:`~rbench.graph.model.PoseGraph` of a registry name, ``synthetic:`` spec
    or file path; ``read``: the reader options (toro_dialect, skip_unknown, ...)."""
    from rbench.graph import registry

    return registry.load_dataset(source, **(read or {}))


def graph_format(path, fmt: str | None = None) -> str:
    """The file format to write ``path`` in: ``fmt`` if given, else by its extension."""
    from rbench.graph import io

    return io.format_for_path(path, fmt)


def write_graph(graph, path, fmt: str | None = None) -> None:
    """Write ``graph`` to ``path`` as g2o or TORO (``fmt``, default by extension)."""
    from rbench.graph import io

    io.write(graph, path, fmt)


# ------------------------------------------------------------------------------ thresholds
def kernel_info(name: str):
    """``(canonical name, its KernelInfo)`` for a user spelling of a kernel; a ConfigError
    for an unknown one."""
    from rbench.robust.kernels import resolve_name

    canonical = resolve_name(name)
    return canonical, KERNELS[canonical]


def thresholds(kernel: str, threshold: float | None = None, probability: float | None = None,
               dof: int | None = None, origin: str = "all", **params: float) -> dict:
    """What ``rbench thresholds`` prints: the canonical kernel and what each library is
    given for it (:func:`rbench.robust.mapping.report`), rows of ``origin`` only."""
    from rbench.robust.kernels import make_kernel
    from rbench.robust.mapping import report as mapping_report

    return mapping_report(make_kernel(kernel, threshold, probability=probability, dof=dof,
                                      **params), origin)


# ------------------------------------------------------------------------------ sweep
def load_sweep(config: str, on_unsupported: str | None = None):
    """The :class:`~rbench.sweep.SweepSpec` of a sweep TOML (a file or a shipped name)."""
    from rbench.sweep import load

    return load(config, on_unsupported)


def expand_sweep(definition: dict[str, Any], path: str = "<sweep>",
                 on_unsupported: str | None = None):
    """The :class:`~rbench.sweep.SweepSpec` of a sweep definition given as a dict (the
    TOML's tables); ``path`` names it in error messages."""
    from rbench.sweep.config import expand

    return expand(definition, path, on_unsupported)


def describe_sweep(spec, store) -> str:
    """``rbench sweep --dry-run``: the expanded runs, what is stored, an estimate."""
    from rbench.sweep.runner import describe

    return describe(spec, store)


def sweep(spec, store, **options):
    """Run the sweep ``spec`` into ``store`` (:func:`rbench.sweep.run_sweep`'s options:
    jobs, timeout_s, rerun, scheduler, timing, progress, threads); returns its Summary."""
    from rbench.sweep import run_sweep

    return run_sweep(spec, store, **options)


def plain_progress(every_s: float = 10.0):
    """A :func:`sweep` progress callback printing a plain line to stderr at most every
    ``every_s`` seconds (for a log, not a terminal)."""
    from rbench.sweep.progress import plain_progress as progress

    return progress(every_s=every_s)


# ------------------------------------------------------------------------------ store
def default_store() -> Path:
    """Where the result store lives unless told: results/rbench.sqlite."""
    from rbench.store import DEFAULT_PATH

    return DEFAULT_PATH


def open_store(path=None, readonly: bool = False):
    """The result :class:`~rbench.store.Store` at ``path`` (default :func:`default_store`);
    ``readonly``: never created or changed."""
    from rbench.store import Store

    return Store(path or default_store(), readonly=readonly)


def export_runs(store, path, artifacts_of=(), **filters) -> int:
    """The matching runs of ``store`` as a results archive (gzip JSON lines,
    :func:`rbench.store.export_archive`); returns their number."""
    from rbench.store import export_archive

    return export_archive(store, path, artifacts_of, **filters)


def import_runs(store, path) -> tuple[int, int]:
    """The runs of a results archive put into ``store`` (:func:`rbench.store.import_archive`):
    ``(added, already stored)``."""
    from rbench.store import import_archive

    return import_archive(store, path)


def check_archive(path) -> None:
    """A FormatError unless ``path`` begins as a results archive does (its header line)."""
    from rbench.store import check_archive as check

    check(path)


# ------------------------------------------------------------------------------ report
def report(store, sweep: str | None = None, filters=(), success_factor: float = 2.0,
           success_floor: float = 0.05, compare=None):
    """The :class:`~rbench.report.Report` of ``sweep`` in ``store``; ``filters``: strings
    ``KEY=VALUE`` (same key: any of; different keys: all of)."""
    from rbench import report as report_mod
    from rbench.report.tables import parse_filters

    return report_mod.build(store, sweep, parse_filters(filters),
                            report_mod.SuccessRule(success_factor, success_floor), compare)


def report_folder(store_path, sweep: str | None) -> Path:
    """Where a report goes unless told: ``<store dir>/report/<sweep or all>``."""
    from rbench.report import default_output

    return default_output(store_path, sweep)


def write_report(rep, folder, fmt: str = "html", plots: bool = True, trajectories=(),
                 store=None, progress=None) -> list[Path]:
    """Render ``rep`` into ``folder`` as md, csv, html or latex (figures unless not
    ``plots``; ``trajectories``: run keys to draw); returns the files written.
    ``progress(stage)``: told each step as it starts (each dataset's figures, the page)."""
    from rbench.report import write

    return write(rep, folder, fmt, plots=plots, trajectories=trajectories, store=store,
                 progress=progress)


def render_check(result, fmt: str = "text", colour: bool = False) -> str:
    """A :func:`check` result as ``text`` (coloured when ``colour``), ``markdown`` or
    ``junit`` XML."""
    from rbench.check import render_junit, render_markdown, render_text

    if fmt == "text":
        return render_text(result, colour=colour)
    return {"markdown": render_markdown, "junit": render_junit}[fmt](result)

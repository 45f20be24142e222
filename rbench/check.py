"""``rbench check``: a small fixed sweep compared with a committed baseline, for CI.

A check config is a sweep config (:mod:`rbench.sweep.config`) plus a ``[check]`` table
(:func:`load_config`).  :func:`measure` runs the sweep ``repeats`` times through the sweep
runner (isolated processes, a fresh store per repeat) and turns each run into a
:class:`Measurement`: status, ATE, precision/recall, the loop closures it rejected, and its
solver time as a ratio to the time reference (the NumPy L2 solve of the same dataset
measured in the same check, median of the repeats for both), since absolute times on
shared machines are noise.  :func:`compare` matches runs with the baseline by a readable
id (:func:`run_id`, never the store key, which holds library versions) and returns typed
:class:`Finding` s; :func:`render_text`, :func:`render_markdown` and :func:`render_junit`
print them for a CI log, a pull-request comment and a CI test report.
"""
from __future__ import annotations

import csv
import dataclasses
import datetime
import json
import statistics
import tempfile
from pathlib import Path
from typing import Any, Callable, Iterable
from xml.etree import ElementTree as ET

from .errors import ConfigError
from .sweep.config import check_types, field_types, require_known

EXIT_OK, EXIT_ERROR, EXIT_REGRESSION = 0, 1, 4
"""Exit statuses of ``rbench check``: no regression; a user error (bad config, missing
baseline; printed as ``rbench: error: ...``); at least one regression."""

BASELINE_FORMAT = "rbench-check-baseline"
BASELINE_VERSION = 1
REJECT_BELOW = 0.5
"""A loop closure is rejected when its final weight is below this (as
:func:`rbench.metrics.detection` declares outliers)."""

REGRESSION, IMPROVEMENT, WITHIN, NOTE = "regression", "improvement", "within", "note"
CHECK_KEYS = {"repeats", "jobs", "time_reference", "tolerances"}
REFERENCE_KEYS = {"method", "adapter", "graph"}
TOLERANCE_KEYS = {"ate_trans_m": {"abs", "rel"}, "precision": {"abs", "rel"},
                  "recall": {"abs", "rel"}, "rejected": {"abs"},
                  "time_ratio": {"factor", "floor_s"}}


# ------------------------------------------------------------------------------ config
@dataclasses.dataclass(frozen=True)
class Tolerance:
    """How far a metric may move before it counts: ``abs + rel * |baseline|`` for
    numbers, ``abs`` loop closures for the rejected set; for the time ratio a ``factor``
    either way, with times below ``floor_s`` raised to it (timer and scheduler noise)."""

    abs: float = 0.0
    rel: float = 0.0
    factor: float = 1.0
    floor_s: float = 0.0

    def allowed(self, baseline: float) -> float:
        return self.abs + self.rel * abs(baseline)

    def text(self, metric: str) -> str:
        if metric == "time_ratio":
            return f"x{self.factor:g}" + (f", floor {self.floor_s:g} s" if self.floor_s else "")
        if metric == "rejected":
            return f"{self.abs:g} edges"
        parts = [f"abs {self.abs:g}"] + ([f"rel {self.rel:g}"] if self.rel else [])
        return " + ".join(parts)


DEFAULT_TOLERANCES = {
    "ate_trans_m": Tolerance(abs=1e-6, rel=1e-6), "precision": Tolerance(abs=1e-9),
    "recall": Tolerance(abs=1e-9), "rejected": Tolerance(abs=0),
    "time_ratio": Tolerance(factor=6.0, floor_s=0.5)}
"""Accuracy: far above the zero noise measured between repeats and checks; time: above the
x4.2 spread measured between checks on a loaded 2-core machine (configs/ci.toml)."""


@dataclasses.dataclass(frozen=True)
class TimeReference:
    """The run each run's solver time is divided by: ``method`` on ``adapter`` on the
    same dataset's clean graph (``graph = "clean"``) or on the same instance
    (``"same"``)."""

    method: str = "l2"
    adapter: str = "numpy"
    graph: str = "clean"

    @property
    def label(self) -> str:
        return f"{self.method}@{self.adapter} on the " + (
            "clean graph" if self.graph == "clean" else "same instance")


@dataclasses.dataclass(frozen=True)
class CheckConfig:
    """A loaded check config: the sweep to run, how often, how many runs at a time, the
    time reference and the tolerance of each metric."""

    sweep: Any                       # rbench.sweep.SweepSpec
    repeats: int = 3
    jobs: int = 1
    time_reference: TimeReference = TimeReference()
    tolerances: dict = dataclasses.field(default_factory=lambda: dict(DEFAULT_TOLERANCES))


def load_config(name_or_path: str) -> CheckConfig:
    """A check config: a sweep file (a path or a shipped name, ``ci``) whose ``[check]``
    table is taken out and validated here, the rest expanded by the sweep loader.  Every
    run needs its time reference in the sweep and every adapter must be available:
    otherwise a :class:`ConfigError` before anything runs."""
    from .sweep import config as sweep_config

    path, data = sweep_config.read(name_or_path)
    table = data.pop("check", None)
    if not isinstance(table, dict):
        raise ConfigError(f"{path}: a check config needs a [check] table (README: CI "
                          "regression check)")
    cfg = _check_table(str(path), table, sweep_config.expand(data, str(path)))
    _require_available(str(path), cfg)
    _require_datasets(str(path), cfg)
    _require_references(str(path), cfg)
    return cfg


def _check_table(path: str, table: dict, sweep) -> CheckConfig:
    _known(path, "check", table, CHECK_KEYS)
    repeats, jobs = table.get("repeats", 3), table.get("jobs", 1)
    for key, v in (("repeats", repeats), ("jobs", jobs)):
        if not isinstance(v, int) or isinstance(v, bool) or v < 1:
            raise ConfigError(f"{path}: check.{key} = {v!r}: an integer >= 1")
    ref = table.get("time_reference", {})
    _known(path, "check.time_reference", ref, REFERENCE_KEYS)
    check_types(path, "check.time_reference", ref, field_types(TimeReference), lists=False)
    ref = TimeReference(**ref)
    if ref.graph not in ("clean", "same"):
        raise ConfigError(f"{path}: check.time_reference.graph = {ref.graph!r}: 'clean' or "
                          "'same'")
    tols = dict(DEFAULT_TOLERANCES)
    given = table.get("tolerances", {})
    _known(path, "check.tolerances", given, set(TOLERANCE_KEYS))
    for metric, t in given.items():
        _known(path, f"check.tolerances.{metric}", t, TOLERANCE_KEYS[metric])
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and v >= 0
                   for v in t.values()):
            raise ConfigError(f"{path}: check.tolerances.{metric} = {t!r}: numbers >= 0")
        tols[metric] = dataclasses.replace(tols[metric], **{k: float(v) for k, v in t.items()})
    if tols["time_ratio"].factor < 1:
        raise ConfigError(f"{path}: check.tolerances.time_ratio.factor = "
                          f"{tols['time_ratio'].factor:g}: a factor >= 1")
    return CheckConfig(sweep, repeats, jobs, ref, tols)


def _known(path: str, key: str, table, allowed: set) -> None:
    if not isinstance(table, dict):
        raise ConfigError(f"{path}: {key} = {table!r}: a table")
    require_known(path, key, table, allowed)


def _require_available(path: str, cfg: CheckConfig) -> None:
    from .adapter import AdapterUnavailable, get_adapter

    for name in sorted({s.adapter for s in cfg.sweep.runs}):
        try:
            get_adapter(name)
        except AdapterUnavailable as exc:
            raise ConfigError(f"{path}: {exc}; a check runs every adapter it names (install "
                              "it, or remove it from the config and update the baseline)") \
                from None


def _require_datasets(path: str, cfg: CheckConfig) -> None:
    """Registry datasets must be here: a run that cannot load its data would otherwise
    be missing from the check, a regression instead of the user error it is."""
    from . import registry

    for name in sorted({s.dataset for s in cfg.sweep.runs}):
        if name.startswith("synthetic:") or Path(name).is_file():
            continue
        where = registry.availability(registry.get_entry(name))
        if where not in ("data-path", "gtsam", "cache", "generated"):
            raise ConfigError(f"{path}: dataset {name} is {where} here: point "
                              f"{registry.DATA_PATH_ENV} at the public datasets or run "
                              f"`rbench datasets fetch {name}`")


def reference_hash(spec, ref: TimeReference) -> str:
    """The spec hash of ``spec``'s time reference run.  The reference is a yardstick of the
    machine's speed on the dataset, so it starts from the file's poses whatever ``spec``
    starts from (a run from ``--init robust-chordal`` shares the plain L2 run)."""
    from .methods import MethodSpec

    options = dataclasses.replace(spec.options, initial="file")
    return dataclasses.replace(spec, method=MethodSpec.parse(ref.method), adapter=ref.adapter,
                               outliers=None if ref.graph == "clean" else spec.outliers,
                               options=options).hash


def _require_references(path: str, cfg: CheckConfig) -> None:
    have = {s.hash for s in cfg.sweep.runs}
    ref = cfg.time_reference
    for s in cfg.sweep.runs:
        if reference_hash(s, ref) not in have:
            graph = "its clean graph" if ref.graph == "clean" else "the same instance"
            raise ConfigError(
                f"{path}: {s.method.label} on {s.adapter}, {s.dataset} has no time reference: "
                f"the sweep needs {ref.method} on {ref.adapter} on {graph}, from the file's "
                "poses ([check] time_reference)")


# ------------------------------------------------------------------------------ measuring
@dataclasses.dataclass(frozen=True)
class Sample:
    """One run of one repeat: its record and the loop closures it rejected (edge
    indices, None without weights) and the labelled outliers (None without labels)."""

    record: Any
    rejected: tuple | None
    outliers: tuple | None


@dataclasses.dataclass(frozen=True)
class Measurement:
    """What a check compares for one run; :meth:`to_json` is its baseline entry.
    ``time_ratio`` = median solver time over the median solver time of the time
    reference; ``ratio_range`` the smallest and largest per-repeat ratio (noise);
    ``outliers`` (not stored) tells whether a changed rejected set moved edges to their
    right side."""

    id: str
    spec_hash: str
    status: str
    ate_trans_m: float | None
    precision: float | None
    recall: float | None
    rejected: tuple | None
    solver_time_s: float | None
    reference_time_s: float | None
    time_ratio: float | None
    ratio_range: tuple | None = None
    repeats_agree: bool = True
    outliers: tuple | None = dataclasses.field(default=None, compare=False)

    def to_json(self) -> dict[str, Any]:
        """Times to 4 significant digits (they are compared as a factor; fewer digits
        make a reviewable diff), accuracy in full."""
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
             if f.name not in ("id", "outliers", "rejected", "ratio_range")}
        for k in ("solver_time_s", "reference_time_s", "time_ratio"):
            d[k] = _digits(d[k])
        d["rejected"] = None if self.rejected is None else encode_ranges(self.rejected)
        d["rejected_count"] = None if self.rejected is None else len(self.rejected)
        d["ratio_range"] = None if self.ratio_range is None else [
            _digits(v) for v in self.ratio_range]
        return d

    @classmethod
    def from_json(cls, run: str, d: dict[str, Any]) -> "Measurement":
        d = dict(d)
        d.pop("rejected_count", None)
        rej = d.pop("rejected", None)
        rr = d.pop("ratio_range", None)
        return cls(id=run, rejected=None if rej is None else decode_ranges(rej),
                   ratio_range=None if rr is None else tuple(rr), **d)


def _digits(x: float | None, n: int = 4) -> float | None:
    return None if x is None else float(f"{x:.{n}g}")


def encode_ranges(edges: Iterable[int]) -> str:
    """Sorted edge indices as ``"3, 17-20, 5453-8383"`` (outliers are appended to a
    graph, so a good method's rejected set is one range: short and readable)."""
    out, run = [], []
    for e in sorted(edges):
        if run and e == run[-1] + 1:
            run.append(e)
            continue
        if run:
            out.append(_range(run))
        run = [e]
    if run:
        out.append(_range(run))
    return ", ".join(out)


def _range(run: list[int]) -> str:
    return str(run[0]) if len(run) == 1 else f"{run[0]}-{run[-1]}"


def decode_ranges(text: str) -> tuple:
    edges: list[int] = []
    for part in filter(None, (p.strip() for p in text.split(","))):
        a, _, b = part.partition("-")
        edges.extend(range(int(a), int(b or a) + 1))
    return tuple(edges)


def run_id(rec, method_name: str | None = None) -> str:
    """``dataset|outliers|method|adapter``, e.g. ``M3500|random 0.3 seed 1|dcs|gtsam``:
    what a baseline entry is keyed by (readable, and free of library versions)."""
    o = (rec.spec or {}).get("outliers")
    if o is None:
        what = "clean"
    else:
        amount = f"{o['ratio']:g}" if o.get("ratio") is not None else f"count {o['count']}"
        what = f"{o['model']} {amount} seed {o['seed']}"
    return f"{rec.dataset}|{what}|{method_name or rec.method}|{rec.adapter}"


def run_ids(records: list) -> list[str]:
    """:func:`run_id` of each record, the method named with the parameters that differ
    between the sweep's variants of it (as reports do); a spec-hash prefix where two
    runs would still share an id."""
    from .report.tables import method_names

    ids = [run_id(r, m) for r, m in zip(records, method_names(records))]
    seen = {i for i in ids if ids.count(i) > 1}
    return [f"{i}|{r.spec_hash[:8]}" if i in seen else i for i, r in zip(ids, records)]


def read_weights(path: Path) -> tuple[tuple | None, tuple | None]:
    """``(rejected loop closures, labelled outliers)`` from a run's ``weights.csv``
    (:func:`rbench.api.artifacts`); None where the file, the weights or the labels are
    missing."""
    if not path.is_file():
        return None, None
    with path.open(newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    loops = [r for r in rows if r["kind"] == "loop"]
    rejected = None if not loops or any(r["weight"] == "" for r in loops) else tuple(
        int(r["edge"]) for r in loops if float(r["weight"]) < REJECT_BELOW)
    outliers = None if any(r["is_outlier"] == "" for r in rows) else tuple(
        int(r["edge"]) for r in rows if r["is_outlier"] == "1")
    return rejected, outliers


def collect(store, keys: Iterable[str]) -> list[Sample]:
    """The samples of one repeat: each key's record and its weights."""
    return [Sample(store.get(k), *read_weights(store.artifact_dir(k) / "weights.csv"))
            for k in keys]


def measure(cfg: CheckConfig, jobs: int | None = None, store_path=None,
            progress: Callable[[int, int, int], Callable | None] | None = None) -> dict:
    """Run the check's sweep ``cfg.repeats`` times (module doc) and return
    ``{run id: Measurement}``.  Each repeat goes into a fresh temporary store (the store
    skips stored keys), or into ``store_path`` with every run redone.  One BLAS / OpenMP
    thread per run whatever the machine's cores, so that its numbers do not depend on
    them.  ``progress(repeat, repeats, runs)`` gives the sweep runner's progress callback
    of each repeat."""
    from .store import Store
    from .sweep import run_sweep

    repeats = []
    for i in range(cfg.repeats):
        report = progress(i, cfg.repeats, len(cfg.sweep.runs)) if progress else None
        with tempfile.TemporaryDirectory(prefix="rbench-check-") as tmp:
            with Store(store_path or Path(tmp) / "check.sqlite") as store:
                summary = run_sweep(cfg.sweep, store, jobs=jobs or cfg.jobs, threads=1,
                                    rerun="all" if store_path else None, progress=report)
                repeats.append(collect(store, summary.keys))
    return summarize(cfg, repeats)


def summarize(cfg: CheckConfig, repeats: list[list[Sample]]) -> dict:
    """Per run: accuracy of the first repeat (``repeats_agree`` says whether the others
    gave the same), solver time and the reference's as the median over repeats."""
    by_hash: dict[str, list[Sample]] = {}
    for samples in repeats:
        for s in samples:
            by_hash.setdefault(s.record.spec_hash, []).append(s)
    firsts = [v[0] for v in by_hash.values()]
    ids = dict(zip((s.record.spec_hash for s in firsts), run_ids([s.record for s in firsts])))
    refs = {s.hash: reference_hash(s, cfg.time_reference) for s in cfg.sweep.runs}
    out = {}
    for h, samples in by_hash.items():
        ref = by_hash.get(refs.get(h, ""), [])
        out[ids[h]] = _measurement(ids[h], samples, ref, cfg.tolerances["time_ratio"].floor_s)
    return dict(sorted(out.items()))


def _accuracy(s: Sample) -> tuple:
    r = s.record
    return r.status, r.ate_trans_m, r.precision, r.recall, s.rejected


def _median_time(samples: list[Sample]) -> float | None:
    times = [s.record.solver_time_s for s in samples]
    if not times or any(t is None for t in times):
        return None
    return statistics.median(times)


def _ratio(t: float | None, t_ref: float | None, floor_s: float) -> float | None:
    """``t / t_ref``, each raised to ``floor_s`` first; None without both times."""
    if t is None or t_ref is None or max(t_ref, floor_s) <= 0:
        return None
    return max(t, floor_s) / max(t_ref, floor_s)


def _measurement(rid: str, samples: list[Sample], ref: list[Sample],
                 floor_s: float) -> Measurement:
    """Times are stored as measured (medians), the floor acts on the ratios only."""
    first = samples[0]
    t, t_ref = _median_time(samples), _median_time(ref)
    per_repeat = [r for r in (_ratio(a.record.solver_time_s, b.record.solver_time_s, floor_s)
                              for a, b in zip(samples, ref)) if r is not None]
    status, ate, precision, recall, rejected = _accuracy(first)
    return Measurement(
        rid, first.record.spec_hash, status, ate, precision, recall, rejected, t, t_ref,
        _ratio(t, t_ref, floor_s), (min(per_repeat), max(per_repeat)) if per_repeat else None,
        all(_accuracy(s) == _accuracy(first) for s in samples), first.outliers)


# ------------------------------------------------------------------------------ baseline
@dataclasses.dataclass(frozen=True)
class Baseline:
    """A baseline file: where and when it came from, and its runs."""

    runs: dict
    meta: dict


def environment_meta() -> dict[str, Any]:
    """Versions, rbench commit and machine of this process (:mod:`rbench.record`)."""
    from .record import environment

    env = environment()
    return {k: env[k] for k in ("rbench_version", "rbench_commit", "versions", "host",
                                "cpu_model", "machine")}


def baseline_document(cfg: CheckConfig, runs: dict) -> dict[str, Any]:
    """The JSON document ``--update`` writes: format, date, config, environment, and
    one entry per run keyed by its readable id."""
    now = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
    return {"format": BASELINE_FORMAT, "format_version": BASELINE_VERSION,
            "created_at_utc": now, "config": _shown_path(cfg.sweep.path),
            "repeats": cfg.repeats,
            "time_reference": cfg.time_reference.label, **environment_meta(),
            "runs": {k: m.to_json() for k, m in runs.items()}}


def _shown_path(path: str) -> str:
    """A shipped config as ``configs/NAME.toml`` (no machine's checkout path in a
    committed file), any other as given."""
    from .sweep.config import CONFIG_DIR

    p = Path(path).resolve()
    return str(p.relative_to(CONFIG_DIR.parent)) if p.is_relative_to(CONFIG_DIR) else path


def write_baseline(path, doc: dict[str, Any]) -> None:
    """Indented, sorted keys, one trailing newline: reviewable in a diff."""
    from .output import atomic_write

    atomic_write(path, json.dumps(doc, indent=1, sort_keys=True, allow_nan=False) + "\n",
                 "--baseline")


def read_baseline(path) -> Baseline:
    """A baseline file; a missing or malformed one is a :class:`ConfigError` saying how
    to make one."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"no baseline at {path}: create it with `rbench check --update "
                          f"--baseline {path}` and commit it")
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: not a baseline (not JSON: {exc})") from None
    if not isinstance(doc, dict) or doc.get("format") != BASELINE_FORMAT:
        raise ConfigError(f"{path}: not an rbench check baseline (no \"format\": "
                          f"\"{BASELINE_FORMAT}\")")
    if doc.get("format_version") != BASELINE_VERSION:
        raise ConfigError(f"{path}: baseline format version {doc.get('format_version')!r}; "
                          f"this rbench reads {BASELINE_VERSION}")
    try:
        runs = {k: Measurement.from_json(k, v) for k, v in doc["runs"].items()}
    except (KeyError, TypeError, ValueError) as exc:
        raise ConfigError(f"{path}: malformed baseline run ({exc})") from None
    return Baseline(runs, {k: v for k, v in doc.items() if k != "runs"})


# ------------------------------------------------------------------------------ comparing
@dataclasses.dataclass(frozen=True)
class Finding:
    """One metric of one run that moved (or a run missing or new): ``verdict`` is
    ``regression`` (fails the check), ``improvement``, ``within`` (moved within its
    tolerance) or ``note``; values as printed; ``factor``: a time ratio's move."""

    run: str
    metric: str
    verdict: str
    baseline: str
    current: str
    change: str = ""
    tolerance: str = ""
    factor: float | None = None


def compare(baseline: dict, current: dict, tolerances: dict) -> list[Finding]:
    """Every difference between two ``{run id: Measurement}`` maps, regressions first.
    A baseline run that did not run is a regression, a run the baseline lacks a note."""
    out = [Finding(k, "run", REGRESSION, "present", "not run") for k in baseline
           if k not in current]
    out += [Finding(k, "run", NOTE, "absent", "new run (not in the baseline)")
            for k in current if k not in baseline]
    for k in sorted(set(baseline) & set(current)):
        out += compare_run(baseline[k], current[k], tolerances)
    order = {REGRESSION: 0, IMPROVEMENT: 1, NOTE: 2, WITHIN: 3}
    return sorted(out, key=lambda f: order[f.verdict])


def compare_run(b: Measurement, c: Measurement, tol: dict) -> list[Finding]:
    """The findings of one run present in both."""
    found = [_status(b, c),
             _number(b, c, "ate_trans_m", tol["ate_trans_m"], lower_is_better=True),
             _number(b, c, "precision", tol["precision"], lower_is_better=False),
             _number(b, c, "recall", tol["recall"], lower_is_better=False),
             _rejected(b, c, tol["rejected"]), _time(b, c, tol["time_ratio"])]
    if b.spec_hash != c.spec_hash:
        found.append(Finding(c.id, "spec_hash", NOTE, b.spec_hash[:12], c.spec_hash[:12],
                             "the run's spec changed (config or rbench's spec format)"))
    if not c.repeats_agree:
        found.append(Finding(c.id, "repeats", NOTE, "", "accuracy differs between repeats",
                             "the first repeat is compared"))
    return [f for f in found if f is not None]


_STATUS_RANK = {"converged": 2, "max-iterations": 1}


def _status(b: Measurement, c: Measurement) -> Finding | None:
    if b.status == c.status:
        return None
    better = _STATUS_RANK.get(c.status, 0) > _STATUS_RANK.get(b.status, 0)
    return Finding(c.id, "status", IMPROVEMENT if better else REGRESSION, b.status, c.status,
                   "", "equal")


def fmt(v) -> str:
    return "null" if v is None else f"{v:.6g}"


def _number(b: Measurement, c: Measurement, name: str, tol: Tolerance,
            lower_is_better: bool) -> Finding | None:
    x, y = getattr(b, name), getattr(c, name)
    if x == y:
        return None
    if x is None or y is None:
        return Finding(c.id, name, REGRESSION, fmt(x), fmt(y), "null vs a number",
                       tol.text(name))
    d = y - x
    change = f"{d:+.3g}" + (f" ({d / abs(x):+.2%})" if x else "")
    if abs(d) <= tol.allowed(x):
        verdict = WITHIN
    else:
        verdict = REGRESSION if (d > 0) == lower_is_better else IMPROVEMENT
    return Finding(c.id, name, verdict, fmt(x), fmt(y), change, tol.text(name))


def _rejected(b: Measurement, c: Measurement, tol: Tolerance) -> Finding | None:
    """The rejected loop closures.  More than ``tol.abs`` edges flipped is a regression,
    unless labels show every flipped edge moved to its right side (a newly rejected
    outlier, a newly accepted inlier): an improvement."""
    x, y = b.rejected, c.rejected
    if x == y:
        return None
    count = lambda s: "null" if s is None else f"{len(s)} rejected"  # noqa: E731
    if x is None or y is None:
        return Finding(c.id, "rejected", REGRESSION, count(x), count(y), "null vs a set",
                       tol.text("rejected"))
    now_rejected, now_accepted = sorted(set(y) - set(x)), sorted(set(x) - set(y))
    change = ", ".join(p for p in (_edges("+", now_rejected, "rejected"),
                                   _edges("-", now_accepted, "accepted")) if p)
    if len(now_rejected) + len(now_accepted) <= tol.abs:
        verdict = WITHIN
    elif c.outliers is not None and set(now_rejected) <= set(c.outliers) \
            and not set(now_accepted) & set(c.outliers):
        verdict = IMPROVEMENT
    else:
        verdict = REGRESSION
    return Finding(c.id, "rejected", verdict, count(x), count(y), change,
                   tol.text("rejected"))


def _edges(sign: str, edges: list[int], what: str, show: int = 5) -> str:
    if not edges:
        return ""
    more = f", ... {len(edges) - show} more" if len(edges) > show else ""
    return f"{sign}{len(edges)} {what} ({', '.join(map(str, edges[:show]))}{more})"


def _time(b: Measurement, c: Measurement, tol: Tolerance) -> Finding | None:
    """The solver time ratio: beyond ``tol.factor`` either way."""
    x, y = b.time_ratio, c.time_ratio
    if x is None or y is None or x == y:
        return None
    factor = y / x
    if 1 / tol.factor <= factor <= tol.factor:
        verdict = WITHIN
    else:
        verdict = REGRESSION if factor > 1 else IMPROVEMENT
    return Finding(c.id, "time_ratio", verdict, f"{x:.3g}", f"{y:.3g}", f"x{factor:.2f}",
                   tol.text("time_ratio"), factor)


def environment_changes(old: dict, new: dict) -> list[str]:
    """What differs between two baselines' environments (versions, machine, commit)."""
    lines = []
    ov, nv = old.get("versions", {}), new.get("versions", {})
    for k in sorted(set(ov) | set(nv)):
        if ov.get(k) != nv.get(k):
            lines.append(f"{k}: {ov.get(k, '-')} -> {nv.get(k, '-')}")
    for k in ("rbench_version", "rbench_commit", "host", "cpu_model"):
        if old.get(k) != new.get(k):
            lines.append(f"{k}: {old.get(k, '-')} -> {new.get(k, '-')}")
    return lines


# ------------------------------------------------------------------------------ the check
@dataclasses.dataclass(frozen=True)
class CheckResult:
    """A check's outcome: the runs measured, the findings against the baseline (empty
    when there was none), its metadata, and whether the baseline was rewritten."""

    config: CheckConfig
    current: dict
    findings: list
    baseline_path: str
    baseline_meta: dict
    updated: bool = False
    wall_s: float = 0.0

    def count(self, verdict: str) -> int:
        return sum(f.verdict == verdict for f in self.findings)

    @property
    def exit_status(self) -> int:
        """``EXIT_REGRESSION`` on any regression (never after ``--update``)."""
        return EXIT_REGRESSION if self.count(REGRESSION) and not self.updated else EXIT_OK


def run_check(config: str = "ci", baseline="results/baseline.json", update: bool = False,
              jobs: int | None = None, store=None, progress=None) -> CheckResult:
    """Load ``config``, read the baseline (missing: an error, unless ``update``), measure,
    compare; with ``update`` write the new baseline (the findings are then the diff
    against the old one, if any)."""
    import time

    t0 = time.perf_counter()
    cfg = load_config(config)
    if jobs is not None and jobs < 1:
        raise ConfigError(f"--jobs must be >= 1, got {jobs}")
    old = read_baseline(baseline) if not update or Path(baseline).is_file() else None
    current = measure(cfg, jobs, store, progress)
    findings = compare(old.runs, current, cfg.tolerances) if old else []
    meta = old.meta if old else {}
    if update:
        doc = baseline_document(cfg, current)
        write_baseline(baseline, doc)
        meta = {**{k: v for k, v in doc.items() if k != "runs"},
                "environment_changes": environment_changes(meta, doc) if old else []}
    return CheckResult(cfg, current, findings, str(baseline), meta, update,
                       time.perf_counter() - t0)


# ------------------------------------------------------------------------------ rendering
HEAD = ["verdict", "run", "metric", "baseline", "current", "change", "tolerance"]


def _rows(result: CheckResult, within: bool) -> list[list[str]]:
    """The findings to print: regressions, improvements and notes; with ``within`` (the
    ``--update`` diff) also accuracy changes within tolerance (time ratios always move a
    little: :func:`summary_line` counts them)."""
    return [[f.verdict, f.run, f.metric, f.baseline, f.current, f.change, f.tolerance]
            for f in result.findings
            if f.verdict != WITHIN or (within and f.metric != "time_ratio")]


def summary_line(result: CheckResult) -> str:
    n = {v: result.count(v) for v in (REGRESSION, IMPROVEMENT, WITHIN, NOTE)}
    what = "baseline updated" if result.updated else (
        "REGRESSION" if n[REGRESSION] else "no regression")
    moves = [max(f.factor, 1 / f.factor) for f in result.findings if f.factor]
    largest = f"; largest time-ratio move x{max(moves):.2f}" if moves else ""
    return (f"rbench check: {what}: {len(result.current)} runs x {result.config.repeats} "
            f"repeats in {result.wall_s:.0f} s; {n[REGRESSION]} regressions, "
            f"{n[IMPROVEMENT]} improvements, {n[NOTE]} notes, {n[WITHIN]} changes within "
            f"tolerance{largest}; exit {result.exit_status}")


def _header(result: CheckResult) -> list[str]:
    m = result.baseline_meta
    lines = [f"config {_shown_path(result.config.sweep.path)}; time: solver time / "
             f"{result.config.time_reference.label} (median of {result.config.repeats})"]
    if m:
        verb = "wrote" if result.updated else "against"
        lines.append(f"baseline {verb} {result.baseline_path}: {m.get('created_at_utc')}, "
                     f"{m.get('host')} ({m.get('cpu_model')}), rbench "
                     f"{m.get('rbench_commit') or m.get('rbench_version')}")
    lines += [f"environment changed: {c}" for c in m.get("environment_changes", [])]
    return lines


def render_text(result: CheckResult, colour: bool = False) -> str:
    """The CI log: header, an aligned table of what moved (with ``--update`` also the
    changes within tolerance: the diff), the summary line.  ``colour``: ANSI colours on
    the verdict (only for a terminal)."""
    rows = _rows(result, within=result.updated)
    lines = _header(result)
    if rows:
        widths = [max(len(r[i]) for r in [HEAD] + rows) for i in range(len(HEAD))]
        for r in [HEAD] + rows:
            cells = [v.ljust(w) for v, w in zip(r, widths)]
            if colour and r is not HEAD:
                cells[0] = _colour(r[0], cells[0])
            lines.append("  ".join(cells).rstrip())
    elif result.baseline_meta and not result.updated:
        lines.append(QUIET)
    lines.append(summary_line(result))
    return "\n".join(lines)


QUIET = "no metric moved beyond its tolerance"


def _colour(verdict: str, text: str) -> str:
    code = {REGRESSION: "31;1", IMPROVEMENT: "32", NOTE: "33"}.get(verdict)
    return f"\x1b[{code}m{text}\x1b[0m" if code else text


def render_markdown(result: CheckResult) -> str:
    """The same for a pull-request comment: a summary, the table, how to update."""
    rows = _rows(result, within=result.updated)
    lines = [f"### {summary_line(result)}", ""] + [f"* {h}" for h in _header(result)] + [""]
    if rows:
        esc = lambda v: v.replace("|", "\\|")  # noqa: E731 -- run ids hold pipes
        lines += ["| " + " | ".join(HEAD) + " |", "|" + "---|" * len(HEAD)]
        lines += ["| " + " | ".join(esc(v) for v in r) + " |" for r in rows]
        lines.append("")
    elif result.baseline_meta and not result.updated:
        lines += [QUIET + ".", ""]
    if result.count(REGRESSION) and not result.updated:
        lines.append("If the change is intended: `rbench check --update` and commit the "
                     "baseline.")
    return "\n".join(lines) + "\n"


def render_junit(result: CheckResult) -> str:
    """JUnit XML: one testcase per run (baseline and current), a ``failure`` per
    regression, improvements and notes in ``system-out``."""
    by_run: dict[str, list[Finding]] = {k: [] for k in sorted(
        set(result.current) | {f.run for f in result.findings})}
    for f in result.findings:
        by_run[f.run].append(f)
    failures = sum(any(f.verdict == REGRESSION for f in fs) for fs in by_run.values())
    suites = ET.Element("testsuites", name="rbench check")
    suite = ET.SubElement(suites, "testsuite", name="rbench check", tests=str(len(by_run)),
                          failures=str(failures), errors="0", skipped="0",
                          time=f"{result.wall_s:.3f}")
    for run, fs in by_run.items():
        case = ET.SubElement(suite, "testcase", classname="rbench.check." + run.split("|")[0],
                             name=run, time=_case_time(result.current.get(run)))
        for f in fs:
            text = (f"{f.metric}: baseline {f.baseline}, current {f.current}"
                    + (f", change {f.change}" if f.change else "")
                    + (f", tolerance {f.tolerance}" if f.tolerance else ""))
            if f.verdict == REGRESSION:
                ET.SubElement(case, "failure", message=text, type=f.metric).text = text
        notes = [f"{f.verdict}: {f.metric} {f.baseline} -> {f.current} {f.change}".rstrip()
                 for f in fs if f.verdict != REGRESSION]
        if notes:
            ET.SubElement(case, "system-out").text = "\n".join(notes)
    ET.indent(suites)
    return ET.tostring(suites, encoding="unicode", xml_declaration=True) + "\n"


def _case_time(m: Measurement | None) -> str:
    return f"{m.solver_time_s:.3f}" if m is not None and m.solver_time_s is not None else "0"

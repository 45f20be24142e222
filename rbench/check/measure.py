"""Measuring a check: run its sweep ``repeats`` times and turn every run into a
:class:`Measurement`.

Each repeat runs in a fresh store through the sweep runner (isolated processes, one BLAS
thread per run), with the yardstick (:mod:`rbench.check.yardstick`) timed before the
repeats, about once a second while they run, and after them.  A run's accuracy fields are those of the first repeat, with
their ``spread`` over the repeats (how reproducible the run is); its time is the median of
its per-repeat solver times divided by the yardstick.
"""
from __future__ import annotations

import csv
import dataclasses
import statistics
import tempfile
from pathlib import Path
from typing import Any, Callable, Iterable

from rbench.check import yardstick as yardstick_mod
from rbench.check.config import NUMBER_FIELDS, CheckConfig
from rbench.graph.outliers import model_name

REJECT_BELOW = 0.5
"""A loop closure is rejected when its final weight is below this (as
:func:`rbench.graph.metrics.detection` declares outliers)."""


@dataclasses.dataclass(frozen=True)
class Sample:
    """One run of one repeat: its record, the loop closures it rejected (edge indices,
    None without weights) and the labelled outliers (None without labels)."""

    record: Any
    rejected: tuple | None
    outliers: tuple | None


@dataclasses.dataclass(frozen=True)
class Measurement:
    """What a check compares for one run; :meth:`to_json` is its baseline entry.
    ``time_ratio`` = median solver time / the check's yardstick; ``ratio_range`` the
    smallest and largest per-repeat ratio; ``spread`` the largest deviation of each
    accuracy field between repeats (0 everywhere for a reproducible run; for ``status``
    and ``rejected`` the number of repeats / edges that differ); ``outliers`` (not
    stored) tells whether a changed rejected set moved edges to their right side."""

    id: str
    spec_hash: str
    status: str
    iterations: int | None
    cost: float | None
    ate_trans_m: float | None
    ate_rot_deg: float | None
    precision: float | None
    recall: float | None
    rejected: tuple | None
    solver_time_s: float | None
    time_ratio: float | None
    ratio_range: tuple | None = None
    spread: dict = dataclasses.field(default_factory=dict)
    outliers: tuple | None = dataclasses.field(default=None, compare=False)

    @property
    def adapter(self) -> str:
        return self.id.split("|")[3] if self.id.count("|") >= 3 else ""

    def to_json(self) -> dict[str, Any]:
        """Times to 4 significant digits (compared as a factor; fewer digits make a
        reviewable diff), accuracy in full."""
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
             if f.name not in ("id", "outliers", "rejected", "ratio_range")}
        for k in ("solver_time_s", "time_ratio"):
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
        what = f"{model_name(o)} {amount} seed {o['seed']}"
    return f"{rec.dataset}|{what}|{method_name or rec.method}|{rec.adapter}"


def run_ids(records: list) -> list[str]:
    """:func:`run_id` of each record, the method named with the parameters that differ
    between the sweep's variants of it (as reports do); a spec-hash prefix where two
    runs would still share an id."""
    from rbench.report.tables import method_names

    ids = [run_id(r, m) for r, m in zip(records, method_names(records))]
    seen = {i for i in ids if ids.count(i) > 1}
    return [f"{i}|{r.spec_hash[:8]}" if i in seen else i for i, r in zip(ids, records)]


def read_weights(path: Path) -> tuple[tuple | None, tuple | None]:
    """``(rejected loop closures, labelled outliers)`` from a run's ``weights.csv``
    (:func:`rbench.run.spec.artifacts`); None where the file, the weights or the labels are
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


@dataclasses.dataclass(frozen=True)
class Measured:
    """A check's measurements: ``{run id: Measurement}`` and the yardstick they share."""

    runs: dict
    yardstick: yardstick_mod.Yardstick


def measure(cfg: CheckConfig, jobs: int | None = None, store_path=None,
            progress: Callable[[int, int, int], Callable | None] | None = None) -> Measured:
    """Run the check's sweep ``cfg.repeats`` times (module doc).  Each repeat goes into a
    fresh temporary store (the store skips stored keys), or into ``store_path`` with every
    run redone.  ``progress(repeat, repeats, runs)`` gives the sweep runner's progress
    callback of each repeat."""
    from rbench.store import Store
    from rbench.sweep import run_sweep

    repeats, timings = [], yardstick_mod.timings(cfg.yardstick_repeats)
    with yardstick_mod.Sampler() as sampler:
        for i in range(cfg.repeats):
            report = progress(i, cfg.repeats, len(cfg.sweep.runs)) if progress else None
            with tempfile.TemporaryDirectory(prefix="rbench-check-") as tmp:
                with Store(store_path or Path(tmp) / "check.sqlite") as store:
                    summary = run_sweep(cfg.sweep, store, jobs=jobs or cfg.jobs, threads=1,
                                        rerun="all" if store_path else None, progress=report)
                    repeats.append(collect(store, summary.keys))
    timings += sampler.timings + yardstick_mod.timings(cfg.yardstick_repeats)
    stick = yardstick_mod.Yardstick(tuple(timings))
    return Measured(summarize(repeats, stick.seconds), stick)


def summarize(repeats: list[list[Sample]], yardstick_s: float) -> dict:
    """``{run id: Measurement}`` from the samples of every repeat."""
    by_hash: dict[str, list[Sample]] = {}
    for samples in repeats:
        for s in samples:
            by_hash.setdefault(s.record.spec_hash, []).append(s)
    firsts = [v[0] for v in by_hash.values()]
    ids = dict(zip((s.record.spec_hash for s in firsts), run_ids([s.record for s in firsts])))
    out = {ids[h]: measurement(ids[h], samples, yardstick_s) for h, samples in by_hash.items()}
    return dict(sorted(out.items()))


def spread(samples: list[Sample]) -> dict:
    """The largest deviation of each accuracy field from the first repeat's value."""
    first = samples[0]
    out: dict[str, float] = {}
    for f in NUMBER_FIELDS:
        a = getattr(first.record, f)
        devs = [abs(getattr(s.record, f) - a) for s in samples[1:]
                if a is not None and getattr(s.record, f) is not None]
        nulls = sum((getattr(s.record, f) is None) != (a is None) for s in samples[1:])
        out[f] = float("inf") if nulls else max(devs, default=0.0)
    it = first.record.iterations
    out["iterations"] = max((abs((s.record.iterations or 0) - (it or 0)) for s in samples[1:]),
                            default=0)
    out["status"] = sum(s.record.status != first.record.status for s in samples[1:])
    out["rejected"] = max((len(set(s.rejected or ()) ^ set(first.rejected or ()))
                           + ((s.rejected is None) != (first.rejected is None))
                           for s in samples[1:]), default=0)
    return out


def measurement(rid: str, samples: list[Sample], yardstick_s: float) -> Measurement:
    """One run's :class:`Measurement` over its repeats."""
    first = samples[0].record
    times = [s.record.solver_time_s for s in samples]
    ratios = None if any(t is None for t in times) else [t / yardstick_s for t in times]
    return Measurement(
        rid, first.spec_hash, first.status, first.iterations, first.cost, first.ate_trans_m,
        first.ate_rot_deg, first.precision, first.recall, samples[0].rejected,
        None if ratios is None else statistics.median(times),
        None if ratios is None else statistics.median(ratios),
        None if ratios is None else (min(ratios), max(ratios)), spread(samples),
        samples[0].outliers)

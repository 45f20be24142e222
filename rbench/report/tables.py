"""From stored runs to report tables (pandas).

:func:`runs_frame` flattens records into one row per run (dataset, method, adapter, outlier
level, seed, status, ATE, detection, time, success); :func:`cells` aggregates them per
dataset x method x adapter x level with :mod:`.stats`; :func:`dataset_tables` lays the cells
out as :class:`Table` objects (rows method x adapter, columns level) that
:mod:`.render` writes as Markdown, LaTeX or HTML.

The outlier level is stated in both of the literature's conventions: the ratio R =
outliers / loop closures of the solved graph (riSAM, IPC) and the count n (Vertigo, the
switchable-constraints papers).  Runs are grouped by what was asked (``level``: a ratio, a
count, the clean graph, a labelled file as given, an unlabelled one) and each label adds
the other convention (``R 0.3 (n = 43)``, ``n = 40 (R 0.388)``); ``ratio`` (R as asked, or
of the solved graph) orders the levels and is the figures' x axis.

Rules: a run whose status is not ``converged``/``max-iterations`` is a failure -- counted in
its cell ("1/4 failed: timeout"), never in a median; ``unsupported`` rows show as
"unsupported"; an ATE that is null (no reference) is "n/a", never 0; a row with a run whose
reference was flagged unsound (``reference_ok`` false) is marked with a dagger.
"""
from __future__ import annotations

import dataclasses
import math
from collections import Counter
from typing import Any, Iterable, Sequence

import pandas as pd

from rbench.errors import ConfigError
from rbench.graph.outliers import model_name
from rbench.report import stats
from rbench.run import hints
from rbench.run.record import OBJECTIVE_VERDICTS, objective_verdict, ratio_text

OK_STATUSES = ("converged", "max-iterations")
UNSUPPORTED = "unsupported"
FILTER_KEYS = ("dataset", "method", "adapter", "status", "ratio", "count", "seed", "model",
               "init")
UNSOUND_MARK = "†"
UNSOUND_NOTE = (f"{UNSOUND_MARK} at least one run of the row has a reference flagged unsound "
                "(reference_ok = false): its ATE may be measured against a wrong trajectory.")
START_MARK = "‡"
#: a cell's bootstrap CI of the median is shown only from this many finished runs (seeds):
#: from fewer it is too wide and too thin to quote
CI_MIN_RUNS = 5
CLEAN, GIVEN, UNLABELLED = "clean", "as given", "unlabelled"
OUTLIER_NOTE = ("Outliers: R = outliers / loop closures of the solved graph (as riSAM and IPC "
                "state them), n = their number (as Vertigo and the switchable-constraints "
                "papers do); a column is labelled by what was asked, the other beside it.")


# ------------------------------------------------------------------------------ levels
def level(rec) -> tuple[str, float]:
    """What outlier level the run was asked for, as a grouping key, and its R (what orders
    the levels; NaN when unknown): ``ratio=R`` (a ratio spec: R as asked), ``count=N`` (a
    count spec: R of the solved graph), ``clean`` (no outliers), ``as given`` (a labelled
    graph without a spec: R of its labels) or ``unlabelled``."""
    o = (rec.spec or {}).get("outliers") if isinstance(rec.spec, dict) else None
    measured = math.nan if rec.outlier_ratio is None else rec.outlier_ratio
    if o and o.get("ratio"):
        return f"ratio={float(o['ratio'])!r}", float(o["ratio"])
    if o and o.get("count"):
        return f"count={int(o['count'])}", measured
    if rec.outliers is None:
        return UNLABELLED, math.nan
    return (CLEAN, 0.0) if rec.outliers == 0 else (GIVEN, measured)


def level_title(lvl: str) -> str:
    """A level as asked: ``clean``, ``R 0.3``, ``n = 40``, ``as given``, ``unlabelled``."""
    kind, _, value = lvl.partition("=")
    if kind == "ratio":
        return f"R {ratio_text(float(value))}"
    return f"n = {value}" if kind == "count" else lvl


def level_detail(lvl: str, ratio, counts) -> str:
    """The convention a level's title does not state, for one dataset (``ratio``: its R,
    ``counts``: its runs' outlier counts): ``n = 43`` for a ratio, ``R 0.388`` for a
    count, both for a graph as given, nothing for the clean and unlabelled ones."""
    kind = lvl.partition("=")[0]
    n = "n = " + counts_text(counts)
    r = "R " + ratio_text(None if ratio is None or is_nan(ratio) else ratio, "–")
    return {"ratio": n, "count": r, GIVEN: f"{r}, {n}"}.get(kind, "")


def level_label(lvl: str, ratio, counts) -> str:
    """Both conventions: ``R 0.3 (n = 43)``, ``n = 40 (R 0.388)``, ``as given (R 0.3, n =
    43)``, ``clean``, ``unlabelled``."""
    detail = level_detail(lvl, ratio, counts)
    return level_title(lvl) + (f" ({detail})" if detail else "")


def counts_text(counts) -> str:
    """Distinct outlier counts as ``43`` or ``40–42`` (``–`` when none is known)."""
    known = sorted({float(c) for c in counts if c is not None and not is_nan(c)})
    if not known:
        return "–"
    return f"{known[0]:g}" if len(known) == 1 else f"{known[0]:g}–{known[-1]:g}"


def ordered_levels(frame: pd.DataFrame) -> list[str]:
    """The levels of ``frame`` (runs or cells), by R (clean first, unknown R last), then
    by name."""
    lowest: dict[str, float] = {}
    for lvl, r in zip(frame["level"], frame["ratio"]):
        r = math.inf if r is None or is_nan(r) else float(r)
        lowest[lvl] = min(r, lowest.get(lvl, math.inf))
    return sorted(lowest, key=lambda lvl: (lowest[lvl], lvl))


def level_of(frame: pd.DataFrame, lvl: str) -> tuple[float | None, list]:
    """R (median) and the outlier counts of the rows of ``frame`` at level ``lvl``."""
    rows = frame[frame["level"] == lvl]
    return stats.median(rows["ratio"]), list(rows["outliers"])


# ------------------------------------------------------------------------------ runs
def _rejected_share(rec) -> float | None:
    """The share of the solved graph's loop closures the run rejected (weight < 0.5), None
    without detection counts."""
    if rec.tp is None or rec.fp is None or not rec.loop_closures:
        return None
    return (rec.tp + rec.fp) / rec.loop_closures


def _spec_outliers(rec) -> dict | None:
    """The outlier spec dict of ``rec``'s spec (None: a clean run)."""
    return (rec.spec or {}).get("outliers") if isinstance(rec.spec, dict) else None


def _outlier_field(rec, name):
    o = _spec_outliers(rec)
    return None if not o else o.get(name)


def _model(rec) -> str:
    """The run's outlier model by the name it goes by (a riSAM preset's name,
    :func:`rbench.graph.outliers.model_name`), ``clean`` without outliers."""
    o = _spec_outliers(rec)
    return model_name(o) if o else "clean"


def _flat(d: dict, prefix: str = "") -> dict[str, Any]:
    out = {}
    for k, v in (d or {}).items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[prefix + k] = v
    return out


def _label_defaults(label: str) -> dict[str, Any]:
    """Every field of the method ``label`` names at its defaults, flat (empty for a label
    this version cannot parse)."""
    from rbench.robust.methods import MethodSpec
    from rbench.run.presets import PRESETS

    try:
        spec = MethodSpec.parse(PRESETS[label].method if label in PRESETS else label)
    except Exception:  # noqa: BLE001 -- a record from another version: no defaults known
        return {}
    return _flat({**dataclasses.asdict(spec), "params": dict(spec.params)})


def _method_fields(rec, defaults: dict[str, Any]) -> dict[str, Any]:
    """A record's method fields (flat; the ones its spec leaves out at their defaults) and
    its initial guess as ``init``."""
    return {**defaults, **_flat((rec.spec or {}).get("method") or {}),
            "init": rec.init}


def _named(label: str, fields: dict[str, Any], keys) -> str:
    """``label(k=v, ...)``: a method's parameters by their own names (``xi``, not
    ``params.xi``), an unset one as ``default``."""
    def one(k):
        v = fields.get(k)
        return f"{k.removeprefix('params.')}={'default' if v is None else v}"
    return label if not keys else f"{label}({', '.join(one(k) for k in keys)})"


def method_names(recs: Sequence) -> list[str]:
    """Each record's method label, with the method parameters (and the initial guess)
    that differ between runs of the same label appended (``huber(threshold=1.345)``,
    ``gnc-tls(init=chordal)``), so that variants of a sweep's method list, and runs from
    different starts, are separate rows, never pooled."""
    defaults = {label: _label_defaults(label) for label in {r.method for r in recs}}
    specs = [_method_fields(r, defaults[r.method]) for r in recs]
    varying: dict[str, list[str]] = {}
    for label in defaults:
        mine = [s for r, s in zip(recs, specs) if r.method == label]
        keys = sorted({k for s in mine for k in s})
        varying[label] = [k for k in keys if len({repr(s.get(k)) for s in mine}) > 1]
    return [_named(r.method, s, varying[r.method]) for r, s in zip(recs, specs)]


def runs_frame(entries: Iterable) -> pd.DataFrame:
    """One row per stored run (``Store.entries`` items or ``(key, RunRecord)`` pairs)."""
    rows = []
    pairs = [(e.key, e.record) if hasattr(e, "record") else tuple(e) for e in entries]
    names = method_names([rec for _, rec in pairs])
    for (key, rec), method in zip(pairs, names):
        lvl, ratio = level(rec)
        rows.append({
            "key": key, "dataset": rec.dataset, "method": method, "adapter": rec.adapter,
            "level": lvl, "ratio": ratio, "count": _outlier_field(rec, "count"),
            "outliers": rec.outliers, "outlier_ratio": rec.outlier_ratio,
            "seed": _outlier_field(rec, "seed"),
            "model": _model(rec), "init": rec.init,
            "status": rec.status, "ok": rec.ok, "ate_m": rec.ate_trans_m,
            "reference": rec.reference, "reference_ok": rec.reference_ok,
            "precision": rec.precision, "recall": rec.recall, "f1": rec.f1,
            "rejected_share": _rejected_share(rec), "start_hint": hints.start_hint(rec),
            "solver_time_s": rec.solver_time_s, "iterations": rec.iterations,
            "start_time_s": None if rec.init == "file" else rec.init_time_s,
            "prefilter_time_s": rec.prefilter_time_s,
            "dim": rec.dim, "verdict": objective_verdict(rec),
        })
    cols = ["key", "dataset", "method", "adapter", "level", "ratio", "count", "outliers",
            "outlier_ratio", "seed", "model", "init", "status",
            "ok", "ate_m", "reference", "reference_ok", "precision", "recall", "f1",
            "rejected_share", "start_hint", "solver_time_s", "iterations", "start_time_s",
            "prefilter_time_s", "dim", "verdict"]
    return by_model(pd.DataFrame(rows, columns=cols, dtype=object))


def by_model(runs: pd.DataFrame) -> pd.DataFrame:
    """A dataset whose runs have more than one outlier model becomes one section per model,
    ``M3500 · group`` in the ``dataset`` column (the dataset's own name stays in
    ``dataset_name``), so that no cell pools two models at the same level (random and
    group outliers at R 0.3 are different experiments); its clean runs belong to every
    section (each needs its L2 baseline and its clean column)."""
    runs = runs.assign(dataset_name=runs["dataset"])
    parts = []
    for ds, g in runs.groupby("dataset", sort=False):
        models = [m for m in dict.fromkeys(g["model"]) if m != CLEAN]
        if len(models) < 2:
            parts.append(g)
            continue
        clean = g[g["model"] == CLEAN]
        parts += [pd.concat([clean, g[g["model"] == m]]).assign(dataset=section(ds, m))
                  for m in models]
    return pd.concat(parts, ignore_index=True) if parts else runs


def section(dataset: str, model: str) -> str:
    """The report section of ``dataset``'s runs with outlier model ``model``."""
    return f"{dataset} · {model}"


def parse_filters(items: Sequence[str]) -> dict[str, list[str]]:
    """``["method=huber", "adapter=gtsam", "method=dcs"]`` -> ``{method: [huber, dcs],
    adapter: [gtsam]}`` (same key: any of; different keys: all of)."""
    out: dict[str, list[str]] = {}
    for item in items:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or key not in FILTER_KEYS or not value.strip():
            raise ConfigError(f"--filter {item!r}: expected KEY=VALUE with KEY one of "
                              f"{', '.join(FILTER_KEYS)}")
        out.setdefault(key, []).append(value.strip())
    return out


def apply_filters(runs: pd.DataFrame, filters: dict[str, list[str]]) -> pd.DataFrame:
    mask = pd.Series(True, index=runs.index)
    for key, values in filters.items():
        if key == "ratio":
            try:
                wanted = [float(v) for v in values]
            except ValueError as exc:
                raise ConfigError(f"--filter ratio={values}: not a number") from exc
            col = runs["ratio"].map(lambda r: any(math.isclose(r, w) for w in wanted))
        elif key == "dataset":       # the dataset's name, or one of its sections
            col = runs["dataset"].isin(values) | runs["dataset_name"].isin(values)
        else:
            col = runs[key].map(lambda v: str(v) in values)
        mask &= col.astype(bool)
    return runs[mask]


# ------------------------------------------------------------------------------ success
def baselines(runs: pd.DataFrame) -> dict[str, float | None]:
    """Per dataset, the median ATE of the finished clean-graph (level ``clean``: no
    outliers, labelled) L2 runs (every adapter): the success rule's baseline.  Without such a run: 0 when every run's ATE is
    measured against the clean-graph L2 optimum (that run's ATE, by definition), else
    None (no bound)."""
    out = {}
    for ds, g in runs.groupby("dataset", sort=False):
        clean = g[(g["level"] == CLEAN) & g["method"].str.fullmatch(r"l2(\(.*\))?")
                  & g["ok"].astype(bool)]
        base = stats.median(clean["ate_m"])
        if base is None and set(g["reference"]) == {"clean-l2-optimum"}:
            base = 0.0
        out[ds] = base
    return out


def add_success(runs: pd.DataFrame, rule: stats.SuccessRule,
                base: dict[str, float | None]) -> pd.DataFrame:
    runs = runs.copy()
    bounds = runs["dataset"].map(lambda d: rule.bound(base.get(d)))
    runs["ate_bound_m"] = bounds
    runs["success"] = [None if st == UNSUPPORTED else rule.succeeded(bool(ok), ate, b)
                       for st, ok, ate, b in zip(runs["status"], runs["ok"], runs["ate_m"],
                                                 bounds)]
    return runs


# ------------------------------------------------------------------------------ cells
def cells(runs: pd.DataFrame) -> pd.DataFrame:
    """One row per dataset x method x adapter x outlier level: R and the outlier count
    (medians over the runs), run counts by outcome, ATE median / quartiles / bootstrap
    95 % CI over the finished runs, success count, detection and time medians.  The tidy
    table of ``--format csv``."""
    rows = []
    for (ds, method, adapter, lvl), g in runs.groupby(
            ["dataset", "method", "adapter", "level"], sort=True, dropna=False):
        ratio, outliers = stats.median(g["ratio"]), stats.median(g["outliers"])
        unsupported = int((g["status"] == UNSUPPORTED).sum())
        g = g[g["status"] != UNSUPPORTED]
        ok = g[g["ok"].astype(bool)]
        failures = Counter(s for s in g["status"] if s not in OK_STATUSES)
        ates = [a for a in ok["ate_m"] if a is not None and not is_nan(a)]
        q = stats.quartiles(ates)
        ci = stats.bootstrap_median_ci(ates)
        succ = [s for s in g["success"] if s is not None]
        verdicts = Counter(v for v in ok["verdict"] if v is not None)
        rows.append({
            "dataset": ds, "method": method, "adapter": adapter, "level": lvl,
            "ratio": ratio, "outliers": outliers,
            "outlier_ratio": stats.median(g["outlier_ratio"]), "runs": len(g), "finished": len(ok), "failed": sum(failures.values()),
            "failures": ", ".join(f"{n} {s}" for s, n in sorted(failures.items())),
            "unsupported": unsupported, "ate_null": len(ok) - len(ates),
            "ate_median_m": stats.median(ates),
            "ate_q25_m": None if q is None else q[0], "ate_q75_m": None if q is None else q[1],
            "ate_iqr_m": stats.iqr(ates),
            "ate_ci95_lo_m": None if ci is None else ci[0],
            "ate_ci95_hi_m": None if ci is None else ci[1],
            "successes": sum(bool(s) for s in succ), "success_of": len(succ),
            "success_rate": (sum(bool(s) for s in succ) / len(succ)) if succ else None,
            "precision": stats.median(ok["precision"]), "recall": stats.median(ok["recall"]),
            "f1": stats.median(ok["f1"]), "rejected_share": stats.median(ok["rejected_share"]),
            "start_hint": next((h for h in ok["start_hint"] if h), None),
            "solver_time_s": stats.median(ok["solver_time_s"]),
            "iterations": stats.median(ok["iterations"]),
            "start_time_s": stats.median(ok["start_time_s"]),
            "prefilter_time_s": stats.median(ok["prefilter_time_s"]),
            "reference": ",".join(sorted({str(r) for r in g["reference"]})),
            "reference_unsound": bool((g["reference_ok"] == False).any()),  # noqa: E712
            **{verdict_column(v): verdicts.get(v, 0) for v in OBJECTIVE_VERDICTS},
            "objective_of": sum(verdicts.values()),
        })
    return pd.DataFrame(rows, dtype=object)


def verdict_column(verdict: str) -> str:
    """The :func:`cells` column counting the runs with objective ``verdict``."""
    return "objective_" + verdict.replace("-", "_")


def is_nan(v) -> bool:
    """Whether ``v`` is a float NaN (a missing number in a pandas column of objects)."""
    return isinstance(v, float) and math.isnan(v)


# ------------------------------------------------------------------------------ tables
@dataclasses.dataclass
class Table:
    """A rendered-to-strings table: a title, a header, rows of cells, notes below."""

    title: str
    header: list[str]
    rows: list[list[str]]
    notes: list[str] = dataclasses.field(default_factory=list)
    anchor: str = ""


def fmt(v, spec: str = "{:.3g}", none: str = "–") -> str:
    if v is None or is_nan(v):
        return none
    return spec.format(v)


def _status_suffix(c) -> str:
    if not c["failed"]:
        return ""
    return f"; {c['failed']}/{c['runs']} failed ({c['failures']})"


def _ate_cell(c) -> str:
    if c["ate_median_m"] is None:
        if c["finished"] and c["ate_null"] == c["finished"]:
            text = "n/a (no reference)"
        else:
            text = "–"
    else:
        seeds = c["finished"] - c["ate_null"]
        text = fmt(c["ate_median_m"])
        if seeds > 1:
            text += f" ({spread_text(c['ate_median_m'], c['ate_iqr_m'])})"
        if seeds >= CI_MIN_RUNS:
            text += f" [{fmt(c['ate_ci95_lo_m'])}–{fmt(c['ate_ci95_hi_m'])}]"
    return text + _status_suffix(c)


def spread_text(median: float, spread: float | None) -> str:
    """``spread`` (an IQR) to the decimals of ``median`` at 3 significant digits (``3.27
    (0.00)``, ``13.4 (4.0)``): a spread below the median's last digit shows as 0, not as
    ``5.6e-17``."""
    if spread is None or is_nan(spread):
        return "–"
    mag = math.floor(math.log10(abs(median))) if median else 0
    return f"{spread:.{max(0, 2 - mag)}f}"


def _success_cell(c) -> str:
    if not c["success_of"]:
        return "–" + _status_suffix(c)
    return f"{c['successes']}/{c['success_of']}" + _status_suffix(c)


def _detection_cell(c) -> str:
    """Always ``precision / recall / F1``, an undefined one (0/0, or no run with weights)
    as ``–``, never 0."""
    return (f"{fmt(c['precision'], '{:.2f}')} / {fmt(c['recall'], '{:.2f}')} / "
            f"{fmt(c['f1'], '{:.2f}')}" + _status_suffix(c))


def _time_cell(c) -> str:
    extra = "".join(f" + {word} {c[k]:.3g} s" for k, word in _OUTSIDE_SOLVER
                    if c.get(k) is not None)
    return (f"{fmt(c['solver_time_s'], '{:.3g}')} s / {fmt(c['iterations'], '{:.0f}')} it"
            + extra + _status_suffix(c))


#: the time a run spends outside its solver time, shown beside it (cell column, word): the
#: method's own initial guess (``--init`` other than the file's, e.g. ``robust-start``'s
#: robust chordal) and a ``pcm+`` method's pre-filter; what a user waits for is the sum
_OUTSIDE_SOLVER = (("start_time_s", "start"), ("prefilter_time_s", "PCM"))

TIME_NOTE = ("+ start: the method's own initial guess (not the file's; robust-start's "
             "robust chordal), + PCM: a pcm+ method's pre-filter, medians over the finished "
             "runs, outside the solver time: what a user waits for is the sum.")


#: the objective diagnostic's short words in a cell (:data:`OBJECTIVE_VERDICTS` in full)
VERDICT_WORDS = {"worse-minimum": "worse minimum", "prefers-answer": "objective prefers",
                 "equal": "at X*"}


def _objective_cell(c) -> str:
    if not c["objective_of"]:
        return "–" + _status_suffix(c)
    parts = [f"{c[verdict_column(v)]} {VERDICT_WORDS[v]}" for v in OBJECTIVE_VERDICTS
             if c[verdict_column(v)]]
    return ", ".join(parts) + f" (of {c['objective_of']})" + _status_suffix(c)


OBJECTIVE_NOTE = ("The method's own objective at its answer against at the clean optimum "
                  "X* (runs with both values): " + "; ".join(
                      f"{VERDICT_WORDS[v]}: {t}" for v, t in OBJECTIVE_VERDICTS.items()) + ".")

METRICS = (
    ("ate", f"ATE (m): median (IQR) over seeds; [bootstrap 95 % CI of the median] where "
            f"a cell has at least {CI_MIN_RUNS} seeds", _ate_cell),
    ("success", "Success (runs within the ATE bound / runs)", _success_cell),
    ("detection", "Outlier detection: precision / recall / F1 (medians)", _detection_cell),
    ("time", "Solver time (median, s) / iterations (median)", _time_cell),
    ("objective", "Objective diagnostic: the answer against X* under the method's objective "
                  "(runs)", _objective_cell),
)


def row_label(method: str, adapter: str) -> str:
    return f"{method} @ {adapter}"


def dataset_tables(cell_df: pd.DataFrame, dataset: str, rule: stats.SuccessRule,
                   bound_m: float | None, baseline_m: float | None) -> list[Table]:
    """The four tables of one dataset (rows method x adapter, columns outlier level, each
    labelled in both conventions), each with the success rule and the dataset's bound
    under it."""
    d = cell_df[cell_df["dataset"] == dataset]
    levels = ordered_levels(d)
    header = ["method @ adapter"] + [level_label(lvl, *level_of(d, lvl)) for lvl in levels]
    keys = sorted({(m, a) for m, a in zip(d["method"], d["adapter"])})
    by = {(c["method"], c["adapter"], c["level"]): c for c in d.to_dict("records")}
    bound_note = (f"{rule.text()}. For {dataset}: clean L2 ATE {fmt(baseline_m, '{:.4g}')} m, "
                  f"bound {fmt(bound_m, '{:.4g}')} m." if bound_m is not None else
                  f"{rule.text()}. For {dataset}: no finished clean-graph L2 run, so success "
                  "is undefined (–).")
    refs = sorted({r for r in d["reference"] for r in str(r).split(",") if r})
    notes = [bound_note, "ATE is measured against: " + ", ".join(refs) + ". Failed runs "
             "(status other than converged / max-iterations) are counted, never in a median."]
    out = []
    starts = start_notes(d)
    unsound = any(bool(c["reference_unsound"]) for c in by.values())
    diagnosed = any(c.get("objective_of") for c in by.values())
    timed_outside = any(c.get(k) is not None for c in by.values() for k, _ in _OUTSIDE_SOLVER)
    for name, title, cell in METRICS:
        if name == "objective" and not diagnosed:     # no run has the diagnostic
            continue
        rows = []
        for m, a in keys:
            cs = [by.get((m, a, lvl)) for lvl in levels]
            mark = f" {UNSOUND_MARK}" if any(c is not None and c["reference_unsound"]
                                             for c in cs) else ""
            mark += f" {START_MARK}" if (m, a) in starts else ""
            row = [row_label(m, a) + mark]
            for c in cs:
                if c is None:
                    row.append("not run")
                elif c["runs"] == 0 and c["unsupported"]:
                    row.append(UNSUPPORTED)
                else:
                    row.append(cell(c))
            rows.append(row)
        out.append(Table(f"{dataset}: {title}", header, rows,
                         notes + ([UNSOUND_NOTE] if unsound else [])
                         + list(dict.fromkeys(starts.values()))
                         + ([OBJECTIVE_NOTE] if name == "objective" else [])
                         + ([TIME_NOTE] if name == "time" and timed_outside else []),
                         anchor=f"{slug(dataset)}-{name}"))
    return out


def start_notes(d: pd.DataFrame) -> dict[tuple[str, str], str]:
    """Per method @ adapter whose runs on the clean graph rejected more than
    :data:`~rbench.run.hints.START_GATE_SHARE` of the loop closures (all true ones) while
    the start put more than that share of them outside the gate (the run's
    :func:`~rbench.run.hints.start_hint`), a note saying why and what to do."""
    hit: dict[str, list[dict]] = {}
    for c in d[d["level"] == CLEAN].to_dict("records"):
        if c["rejected_share"] is not None and c["rejected_share"] > hints.START_GATE_SHARE \
                and c["start_hint"]:
            hit.setdefault(c["method"], []).append(c)
    out = {}
    for method, cs in hit.items():     # one note per method: its adapters start alike
        shares = sorted({f"{c['rejected_share']:.0%}" for c in cs})
        rows = ", ".join(row_label(method, c["adapter"]) for c in cs)
        note = (f"{START_MARK} {rows}: {' to '.join(shares[::max(1, len(shares) - 1)])} of the "
                f"clean graph's loop closures rejected, all of them true: "
                f"{cs[0]['start_hint'].removeprefix('hint: ')}.")
        out.update({(method, c["adapter"]): note for c in cs})
    return out


def slug(s: str) -> str:
    """``s`` as an HTML anchor and file-name part: alphanumerics kept, the rest ``-``,
    lower case."""
    return "".join(ch if ch.isalnum() else "-" for ch in s).strip("-").lower()


# ------------------------------------------------------------------------------ summary
def winners(cell_df: pd.DataFrame) -> list[dict[str, Any]]:
    """Per dataset and outlier level (in :func:`ordered_levels` order), the method @ adapter
    with the highest success rate, ties broken by the lower median ATE (rows without a
    finished run cannot win); with the level's R and outlier counts."""
    out = []
    order = {lvl: i for i, lvl in enumerate(ordered_levels(cell_df))}
    groups = cell_df.groupby(["dataset", "level"], sort=True, dropna=False)
    for (ds, lvl), g in sorted(groups, key=lambda kv: (kv[0][0], order[kv[0][1]])):
        ratio, counts = level_of(g, lvl)
        where = {"dataset": ds, "level": lvl, "ratio": ratio, "counts": counts}
        cands = [c for c in g.to_dict("records") if c["finished"]]
        if not cands:
            out.append({**where, "winner": None})
            continue

        def key(c):
            sr = c["success_rate"] if c["success_rate"] is not None else -1.0
            ate = c["ate_median_m"] if c["ate_median_m"] is not None else math.inf
            return (-sr, ate)
        best = min(cands, key=key)
        out.append({**where, "winner": row_label(best["method"], best["adapter"]),
                    "success": f"{best['successes']}/{best['success_of']}"
                    if best["success_of"] else "–",
                    "ate_median_m": best["ate_median_m"]})
    return out


def summary_table(cell_df: pd.DataFrame) -> Table:
    """Per dataset (rows) and outlier level as asked (columns), the :func:`winners`; each
    cell adds the convention the column does not state for its dataset."""
    ws = winners(cell_df)
    levels = ordered_levels(cell_df)
    datasets = list(dict.fromkeys(w["dataset"] for w in ws))
    by = {(w["dataset"], w["level"]): w for w in ws}
    rows = []
    for ds in datasets:
        row = [ds]
        for lvl in levels:
            w = by.get((ds, lvl))
            if w is None:
                row.append("not run")
                continue
            detail = level_detail(lvl, w["ratio"], w["counts"])
            text = "no finished run" if w["winner"] is None else \
                f"{w['winner']} ({w['success']}, ATE {fmt(w['ate_median_m'])} m)"
            row.append(text + (f"; {detail}" if detail else ""))
        rows.append(row)
    return Table("Summary: best method @ adapter per dataset and outlier level",
                 ["dataset"] + [level_title(lvl) for lvl in levels], rows,
                 ["Best = highest success rate, ties broken by the lower median ATE.",
                  OUTLIER_NOTE], anchor="summary")


# ------------------------------------------------------------------------------ compare
def parse_side(text: str) -> tuple[str, str | None]:
    """``huber`` (every adapter, paired within each) or ``huber@gtsam``."""
    method, _, adapter = text.partition("@")
    return method.strip(), (adapter.strip() or None)


def compare(runs: pd.DataFrame, a: str, b: str) -> tuple[Table, stats.SignTest]:
    """Paired comparison of A and B on the same instances (dataset, outlier level, model,
    seed, and adapter unless both sides name one): lower ATE wins, a failed run loses to a
    finished one.  One row per dataset and level, a total row, a sign test."""
    (ma, aa), (mb, ab) = parse_side(a), parse_side(b)
    if (aa is None) != (ab is None):
        raise ConfigError(f"--compare {a} {b}: give an adapter on both sides or on neither")
    inst = ["dataset", "level", "model", "seed"] + ([] if aa else ["adapter"])

    def side(m, ad):
        s = runs[(runs["method"] == m) & (runs["status"] != UNSUPPORTED)]
        if ad:
            s = s[s["adapter"] == ad]
        return {tuple(r[k] for k in inst): (r["ate_m"] if r["ok"] else None)
                for r in s.to_dict("records")}
    sa, sb = side(ma, aa), side(mb, ab)
    common = sorted(set(sa) & set(sb), key=lambda k: tuple(str(x) for x in k))
    if not common:
        raise ConfigError(f"--compare {a} {b}: no instance has runs of both")
    groups: dict[tuple, list] = {}
    order = {lvl: i for i, lvl in enumerate(ordered_levels(runs))}
    for k in sorted(common, key=lambda k: (str(k[0]), order[k[1]])):
        groups.setdefault((k[0], k[1]), []).append((sa[k], sb[k]))
    rows = []
    for (ds, lvl), pairs in groups.items():
        t = stats.sign_test(pairs)
        rows.append([ds, level_label(lvl, *level_of(runs[runs["dataset"] == ds], lvl)),
                     str(t.wins), str(t.losses), str(t.ties), fmt(t.p_value)])
    total = stats.sign_test([(sa[k], sb[k]) for k in common])
    rows.append(["all", "all", str(total.wins), str(total.losses), str(total.ties),
                 fmt(total.p_value)])
    return Table(f"Paired comparison: {a} vs {b}",
                 ["dataset", "outliers", f"{a} wins", f"{b} wins", "ties", "sign test p"],
                 rows, ["Same instances (dataset, outlier level, outlier model and seed"
                  + ("" if aa else ", adapter") + "); lower ATE wins, a failed run loses to a "
                  "finished one; ties are left out of the two-sided sign test "
                  "(scipy.stats.binomtest, p = 1/2).", total.text(a, b)],
                 anchor="compare"), total

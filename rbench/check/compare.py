"""Comparing a check's measurements with the baseline, in both directions.

The check guards a deterministic benchmark, so *any* move beyond a field's tolerance
fails it, whichever way it goes: a better ATE is as much a change the baseline does not
know about as a worse one, and is accepted only by ``rbench check --update`` (with the
diff in the commit).  Every failing :class:`Finding` still says which way it went:
``changed (worse)``, ``changed (better)`` or plain ``changed`` (cost, iterations, the
spec: no direction), ``slower`` / ``faster`` for times, ``missing`` / ``new`` for runs,
``unreproducible`` for a run whose repeats disagree.  ``within`` (moved inside the
tolerance) and ``note`` never fail.
"""
from __future__ import annotations

import dataclasses
import math

from rbench.check.config import NUMBER_FIELDS, Tolerance
from rbench.check.measure import Measurement

WORSE, BETTER, CHANGED = "changed (worse)", "changed (better)", "changed"
SLOWER, FASTER = "slower", "faster"
MISSING, NEW, UNREPRODUCIBLE = "missing", "new", "unreproducible"
WITHIN, NOTE = "within", "note"
FAILING = (WORSE, BETTER, CHANGED, SLOWER, FASTER, MISSING, NEW, UNREPRODUCIBLE)
"""Verdicts that fail the check (printed first, in this order)."""
ORDER = {v: i for i, v in enumerate(FAILING + (NOTE, WITHIN))}


@dataclasses.dataclass(frozen=True)
class Finding:
    """One field of one run that moved (or a run missing or new, or an adapter's total
    time): ``verdict`` one of the module's verdicts; values as printed; ``factor`` a
    time's move."""

    run: str
    metric: str
    verdict: str
    baseline: str
    current: str
    change: str = ""
    tolerance: str = ""
    factor: float | None = None

    @property
    def fails(self) -> bool:
        return self.verdict in FAILING


def compare(baseline: dict, current: dict, tolerances: dict) -> list[Finding]:
    """Every difference between two ``{run id: Measurement}`` maps, failures first."""
    out = [Finding(k, "run", MISSING, "present", "not run") for k in baseline
           if k not in current]
    out += [Finding(k, "run", NEW, "absent", "not in the baseline") for k in current
            if k not in baseline]
    common = sorted(set(baseline) & set(current))
    for k in common:
        out += compare_run(baseline[k], current[k], tolerances)
    out += adapter_times([baseline[k] for k in common], [current[k] for k in common],
                         tolerances["adapter_time"])
    return sorted(out, key=lambda f: ORDER[f.verdict])


def compare_run(b: Measurement, c: Measurement, tol: dict) -> list[Finding]:
    """The findings of one run present in both."""
    found = [_status(b, c), _count(b, c, "iterations", tol["iterations"]),
             _number(b, c, "cost", tol["cost"], None),
             _number(b, c, "ate_trans_m", tol["ate_trans_m"], lower_is_better=True),
             _number(b, c, "ate_rot_deg", tol["ate_rot_deg"], lower_is_better=True),
             _number(b, c, "precision", tol["precision"], lower_is_better=False),
             _number(b, c, "recall", tol["recall"], lower_is_better=False),
             _rejected(b, c, tol["rejected"]), _time(b, c, tol["time_ratio"])]
    if b.spec_hash != c.spec_hash:
        found.append(Finding(c.id, "spec_hash", CHANGED, b.spec_hash[:12], c.spec_hash[:12],
                             "the run's spec changed (config or rbench's spec format)"))
    found.append(_reproducible(c, tol))
    return [f for f in found if f is not None]


_STATUS_RANK = {"converged": 2, "max-iterations": 1}


def _status(b: Measurement, c: Measurement) -> Finding | None:
    if b.status == c.status:
        return None
    better = _STATUS_RANK.get(c.status, 0) > _STATUS_RANK.get(b.status, 0)
    return Finding(c.id, "status", BETTER if better else WORSE, b.status, c.status, "",
                   "equal")


def fmt(v) -> str:
    return "null" if v is None else f"{v:.6g}"


def _number(b: Measurement, c: Measurement, name: str, tol: Tolerance,
            lower_is_better: bool | None) -> Finding | None:
    """A number beyond ``abs + rel |baseline|`` either way; ``lower_is_better`` None:
    a change without a direction."""
    x, y = getattr(b, name), getattr(c, name)
    if x == y or x is None or y is None:
        return _null(c, name, x, y, tol)
    d = y - x
    change = f"{d:+.3g}" + (f" ({d / abs(x):+.2%})" if x else "")
    if abs(d) <= tol.allowed(x):
        verdict = WITHIN
    elif lower_is_better is None:
        verdict = CHANGED
    else:
        verdict = WORSE if (d > 0) == lower_is_better else BETTER
    return Finding(c.id, name, verdict, fmt(x), fmt(y), change, tol.text(name))


def _null(c: Measurement, name: str, x, y, tol: Tolerance) -> Finding | None:
    """Equal values (None), or null against a number: a change without a direction."""
    if x == y:
        return None
    return Finding(c.id, name, CHANGED, fmt(x), fmt(y), "null vs a number", tol.text(name))


def _count(b: Measurement, c: Measurement, name: str, tol: Tolerance) -> Finding | None:
    x, y = getattr(b, name), getattr(c, name)
    if x == y or x is None or y is None:
        return _null(c, name, x, y, tol)
    verdict = WITHIN if abs(y - x) <= tol.abs else CHANGED
    return Finding(c.id, name, verdict, str(x), str(y), f"{y - x:+d}", tol.text(name))


def _rejected(b: Measurement, c: Measurement, tol: Tolerance) -> Finding | None:
    """The rejected loop closures: more than ``tol.abs`` edges flipped fails; ``better``
    when labels show every flipped edge moved to its right side (a newly rejected
    outlier, a newly accepted inlier), ``worse`` when every one moved to its wrong side,
    plain ``changed`` otherwise."""
    x, y = b.rejected, c.rejected
    if x == y:
        return None
    count = lambda s: "null" if s is None else f"{len(s)} rejected"  # noqa: E731
    if x is None or y is None:
        return Finding(c.id, "rejected", CHANGED, count(x), count(y), "null vs a set",
                       tol.text("rejected"))
    now_rejected, now_accepted = sorted(set(y) - set(x)), sorted(set(x) - set(y))
    change = ", ".join(p for p in (_edges("+", now_rejected, "rejected"),
                                   _edges("-", now_accepted, "accepted")) if p)
    if len(now_rejected) + len(now_accepted) <= tol.abs:
        verdict = WITHIN
    elif c.outliers is None:
        verdict = CHANGED
    else:
        out = set(c.outliers)
        right = set(now_rejected) <= out and not set(now_accepted) & out
        wrong = not set(now_rejected) & out and set(now_accepted) <= out
        verdict = BETTER if right else WORSE if wrong else CHANGED
    return Finding(c.id, "rejected", verdict, count(x), count(y), change,
                   tol.text("rejected"))


def _edges(sign: str, edges: list[int], what: str, show: int = 5) -> str:
    if not edges:
        return ""
    more = f", ... {len(edges) - show} more" if len(edges) > show else ""
    return f"{sign}{len(edges)} {what} ({', '.join(map(str, edges[:show]))}{more})"


def floored(ratio: float, tol: Tolerance) -> float:
    return max(ratio, tol.floor)


def _time(b: Measurement, c: Measurement, tol: Tolerance) -> Finding | None:
    """The solver time in yardsticks, each raised to ``tol.floor``: beyond ``tol.factor``
    either way."""
    x, y = b.time_ratio, c.time_ratio
    if x is None or y is None or x == y:
        return None
    factor = floored(y, tol) / floored(x, tol)
    verdict = WITHIN if 1 / tol.factor <= factor <= tol.factor else (
        SLOWER if factor > 1 else FASTER)
    return Finding(c.id, "time_ratio", verdict, f"{x:.3g}", f"{y:.3g}", f"x{factor:.2f}",
                   tol.text("time_ratio"), factor)


def adapter_times(base: list[Measurement], cur: list[Measurement],
                  tol: Tolerance) -> list[Finding]:
    """Per adapter, the summed time ratios of the runs in both (no floor): a uniform
    slowdown of one adapter moves its sum far more reliably than any one short run."""
    out = []
    for name in sorted({m.adapter for m in cur} - {""}):
        pairs = [(b.time_ratio, c.time_ratio) for b, c in zip(base, cur)
                 if c.adapter == name and b.time_ratio is not None
                 and c.time_ratio is not None]
        x, y = sum(p[0] for p in pairs), sum(p[1] for p in pairs)
        if not pairs or x <= 0 or y <= 0:
            continue
        factor = y / x
        verdict = WITHIN if 1 / tol.factor <= factor <= tol.factor else (
            SLOWER if factor > 1 else FASTER)
        out.append(Finding(f"adapter {name} ({len(pairs)} runs)", "adapter_time", verdict,
                           f"{x:.3g}", f"{y:.3g}", f"x{factor:.2f}",
                           tol.text("adapter_time"), factor))
    return out


def _reproducible(c: Measurement, tol: dict) -> Finding | None:
    """A run whose repeats disagree beyond the tolerances is not a benchmark."""
    def allowed(f: str) -> float:
        if f in NUMBER_FIELDS:
            return tol[f].allowed(getattr(c, f) or 0.0)
        return tol[f].abs if f in tol else 0.0

    bad = [f for f, v in c.spread.items() if v > allowed(f) or math.isinf(v)]
    if not bad:
        return None
    return Finding(c.id, "repeats", UNREPRODUCIBLE, "", "repeats disagree: " + ", ".join(
        f"{f} by {c.spread[f]:.3g}" for f in bad), "the first repeat is compared")


def largest_spread(runs: dict) -> dict:
    """The largest spread of each accuracy field over every run (docs/check.md
    reports it: the reproducibility the tolerances are set against)."""
    out: dict = {}
    for m in runs.values():
        for f, v in m.spread.items():
            out[f] = max(out.get(f, 0), v)
    return out

"""Pure statistics of a report: no store, no pandas, no plotting.

Every function takes plain sequences of floats and returns floats (or None when the
statistic is undefined: an empty sample has no median, never 0).
"""
from __future__ import annotations

import dataclasses
import math
from typing import Iterable, Sequence

import numpy as np

BOOTSTRAP_RESAMPLES = 2000
BOOTSTRAP_SEED = 0
"""The bootstrap's generator seed: a report of the same store is the same report."""


def _clean(values: Iterable[float | None]) -> np.ndarray:
    """The finite values, as a float array (None and NaN dropped)."""
    out = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    return np.asarray(out, dtype=float)


def median(values: Iterable[float | None]) -> float | None:
    x = _clean(values)
    return float(np.median(x)) if x.size else None


def quartiles(values: Iterable[float | None]) -> tuple[float, float] | None:
    """``(q25, q75)`` with linear interpolation (NumPy's default), None when empty."""
    x = _clean(values)
    if not x.size:
        return None
    q25, q75 = np.percentile(x, [25.0, 75.0])
    return float(q25), float(q75)


def iqr(values: Iterable[float | None]) -> float | None:
    q = quartiles(values)
    return None if q is None else q[1] - q[0]


def bootstrap_median_ci(values: Iterable[float | None], level: float = 0.95,
                        resamples: int = BOOTSTRAP_RESAMPLES,
                        seed: int = BOOTSTRAP_SEED) -> tuple[float, float] | None:
    """Percentile bootstrap confidence interval of the median: ``resamples`` samples
    with replacement of the same size, drawn by ``numpy.random.default_rng(seed)``; the
    ``(1 - level) / 2`` and ``(1 + level) / 2`` percentiles of their medians.  One value
    gives ``(v, v)``; none gives None."""
    x = _clean(values)
    if not x.size:
        return None
    if x.size == 1:
        return float(x[0]), float(x[0])
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, x.size, size=(resamples, x.size))
    meds = np.median(x[idx], axis=1)
    lo, hi = np.percentile(meds, [50.0 * (1.0 - level), 50.0 * (1.0 + level)])
    return float(lo), float(hi)


@dataclasses.dataclass(frozen=True)
class SuccessRule:
    """A run succeeds when it finished (converged or at its iteration cap) and its ATE is
    at most ``max(factor * baseline, floor_m)``, where ``baseline`` is the median ATE of the
    clean-graph L2 runs on the same dataset (the best the data allow without outliers)."""

    factor: float = 2.0
    floor_m: float = 0.05

    def bound(self, baseline_m: float | None) -> float | None:
        """The ATE bound for a dataset whose clean-L2 ATE is ``baseline_m`` (None: no
        clean-L2 run, so no bound and success is undefined)."""
        if baseline_m is None:
            return None
        return max(self.factor * baseline_m, self.floor_m)

    def succeeded(self, ok: bool, ate_m: float | None, bound_m: float | None) -> bool | None:
        if bound_m is None:
            return None
        if not ok:
            return False
        if ate_m is None:
            return None
        return ate_m <= bound_m

    def text(self) -> str:
        return (f"success: the run finished (converged or max-iterations) and its ATE <= "
                f"max({self.factor:g} x ATE of the clean-graph L2 run on the same dataset, "
                f"{self.floor_m:g} m)")


@dataclasses.dataclass(frozen=True)
class SignTest:
    wins: int
    losses: int
    ties: int
    p_value: float | None   # two-sided exact binomial test of wins vs losses, p = 1/2

    def text(self, a: str, b: str) -> str:
        p = "-" if self.p_value is None else f"{self.p_value:.3g}"
        return (f"{a} vs {b}: {self.wins} wins, {self.losses} losses, {self.ties} ties "
                f"(sign test p = {p})")


def sign_test(pairs: Sequence[tuple[float | None, float | None]],
              rel_tie: float = 1e-9) -> SignTest:
    """Paired comparison of lower-is-better values ``(a, b)`` on the same instances.  A
    missing value (a failed run) loses to a present one; two missing tie; values within
    ``rel_tie`` (relative) tie.  Ties are left out of the sign test
    (``scipy.stats.binomtest(wins, wins + losses, 0.5)``, two-sided)."""
    from scipy.stats import binomtest

    wins = losses = ties = 0
    for a, b in pairs:
        a = None if a is None or not math.isfinite(a) else float(a)
        b = None if b is None or not math.isfinite(b) else float(b)
        if a is None and b is None:
            ties += 1
        elif b is None:
            wins += 1
        elif a is None:
            losses += 1
        elif abs(a - b) <= rel_tie * max(abs(a), abs(b)):
            ties += 1
        elif a < b:
            wins += 1
        else:
            losses += 1
    n = wins + losses
    p = float(binomtest(wins, n, 0.5).pvalue) if n else None
    return SignTest(wins, losses, ties, p)

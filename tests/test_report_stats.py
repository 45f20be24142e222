"""Golden values of rbench.report.stats (pure functions, no store)."""
import pytest

from rbench.report import stats


def test_median_and_quartiles():
    assert stats.median([3.0, 1.0, 2.0, 4.0]) == 2.5
    assert stats.median([None, float("nan"), 5.0]) == 5.0      # undefined values dropped
    assert stats.median([]) is None and stats.median([None]) is None   # never 0
    assert stats.quartiles([1.0, 2.0, 3.0, 4.0]) == (1.75, 3.25)       # linear interpolation
    assert stats.iqr([float(v) for v in range(1, 21)]) == 9.5
    assert stats.quartiles([]) is None and stats.iqr([]) is None


def test_bootstrap_ci_golden():
    x = [float(v) for v in range(1, 21)]
    # fixed seed 0, 2000 resamples: the same interval every time (and close to the exact
    # order-statistic interval (6, 15) of the median of 20)
    assert stats.bootstrap_median_ci(x) == (6.5, 14.5)
    assert stats.bootstrap_median_ci(x) == stats.bootstrap_median_ci(list(x))
    assert stats.bootstrap_median_ci([0.5, 0.7, 0.2, 0.9, 1.4, 0.3]) == (0.25, 1.15)
    assert stats.bootstrap_median_ci([2.0]) == (2.0, 2.0)
    assert stats.bootstrap_median_ci([None]) is None


def test_sign_test_golden():
    t = stats.sign_test([(1.0, 2.0)] * 9 + [(2.0, 1.0)])
    assert (t.wins, t.losses, t.ties) == (9, 1, 0)
    assert t.p_value == pytest.approx(22 / 1024)          # 2 * (1 + 10) / 2**10
    # a failed run (None) loses to a finished one; two failures and equal values tie
    t = stats.sign_test([(None, 1.0), (1.0, None), (None, None), (1.0, 1.0 + 1e-12)])
    assert (t.wins, t.losses, t.ties) == (1, 1, 2)
    assert t.p_value == 1.0
    assert stats.sign_test([(None, None)]).p_value is None
    assert "3 wins" in stats.sign_test([(0.0, 1.0)] * 3).text("a", "b")


def test_success_rule():
    rule = stats.SuccessRule(factor=2.0, floor_m=0.05)
    assert rule.bound(0.2) == 0.4
    assert rule.bound(0.001) == 0.05                     # the floor (clean-L2-optimum refs)
    assert rule.bound(None) is None
    assert rule.succeeded(True, 0.39, 0.4) is True
    assert rule.succeeded(True, 0.41, 0.4) is False
    assert rule.succeeded(False, 0.01, 0.4) is False     # a failed run never succeeds
    assert rule.succeeded(True, None, 0.4) is None       # no ATE: undefined, not a failure
    assert rule.succeeded(True, 0.1, None) is None
    assert "max(2 x ATE of the clean-graph L2 run" in rule.text()
    assert rule.bound(0.0) == 0.05

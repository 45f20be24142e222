"""rbench.numerics.chi2: the chi-square quantile without importing scipy.stats."""
import numpy as np
import pytest
from scipy import stats

from rbench.numerics import chi2


@pytest.mark.parametrize("dof", [1, 2, 3, 6, 7])
@pytest.mark.parametrize("p", [1e-6, 0.05, 0.5, 0.9, 0.95, 0.99, 0.999, 1 - 1e-9])
def test_ppf_is_scipy_stats_bit_for_bit(p, dof):
    """Every threshold and gate is stated through it: it must be the same number, not a
    close one (a threshold one ulp off can move a weight across a gate)."""
    got = chi2.ppf(p, dof)
    assert isinstance(got, float) and got == float(stats.chi2.ppf(p, dof))


def test_ppf_of_arrays():
    p, d = np.array([0.5, 0.99]), np.array([3, 6])
    np.testing.assert_array_equal(chi2.ppf(p, d), stats.chi2.ppf(p, d))

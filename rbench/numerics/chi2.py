"""The chi-square quantile every threshold and gate in rbench is stated with, without
importing ``scipy.stats``.

``scipy.stats`` takes 0.3-1 s to import (it builds every distribution's docstring), which
every ``rbench run`` and every sweep worker paid for this one function.  :func:`ppf` is
exactly what ``scipy.stats.chi2.ppf`` computes (its ``_ppf``, ``2 gammaincinv(d/2, p)``,
scipy 1.17: bit-identical, ``tests/test_chi2.py``), from ``scipy.special``, which loads in
milliseconds.
"""
from __future__ import annotations

import numpy as np
from scipy import special


def ppf(p, dof):
    """The ``p`` quantile of the chi-square distribution with ``dof`` degrees of freedom
    (``scipy.stats.chi2.ppf(p, dof)``); a float for scalar arguments, else an array."""
    out = 2.0 * special.gammaincinv(np.asarray(dof, float) / 2.0, np.asarray(p, float))
    return float(out) if np.ndim(out) == 0 else out

"""Shared cases of the kernel-mapping tests (tests/test_mapping_*.py): thresholds that are
not 1, so that a k-versus-k² mix-up cannot pass, the x grid [0, 20] and a full (non-diagonal)
information matrix."""
import numpy as np

from rbench.robust.kernels import make_kernel

THRESHOLDS = {"huber": 1.5, "cauchy": 1.2, "geman-mcclure": 1.7, "tukey": 3.0,
              "welsch": 2.2, "fair": 1.3, "pseudo-huber": 1.1, "dcs": 2.0, "tls": 2.5,
              "l2-deadzone": 0.8, "arctan": 1.6, "tolerant": 2.0, "barron": 1.4}
EXTRA = {"tolerant": {"beta": 0.7}, "barron": {"alpha": -1.0}}
X = np.linspace(0.0, 20.0, 2001)
OMEGA = np.array([[4.0, 1.0, 0.5], [1.0, 3.0, -0.4], [0.5, -0.4, 2.0]])


def kernel(name):
    """The canonical kernel ``name`` at its test threshold."""
    if name == "l2":
        return make_kernel("l2")
    return make_kernel(name, THRESHOLDS[name], **EXTRA.get(name, {}))

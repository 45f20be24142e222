"""The ``fast`` GNC schedule (:func:`rbench.robust.gnc.run_fast`, issue 15 "fast at equal
accuracy"): it must end on the ``gtsam`` schedule's inlier set (the NumPy engine's
reproduction of ``GncLMOptimizer``), validate its parameter, and run through the shared
outer loop on g2o and Ceres too.  Timing is BENCHMARKS.md's business, not asserted here."""
import dataclasses

import numpy as np
import pytest

from rbench.solve.interface import SolveOptions, discover, get_adapter
from rbench.errors import ConfigError
from rbench.graph.generators import generate
from rbench.robust.methods import MethodSpec
from rbench.graph.outliers import OutlierSpec, inject


def instance(dim: int, seed: int, ratio: float):
    g = (generate("manhattan2d", n_poses=100, seed=seed) if dim == 2
         else generate("sphere3d", n_rings=5, poses_per_ring=10, seed=seed))
    return inject(g, OutlierSpec(ratio=ratio, seed=seed))


def solve(adapter: str, g, schedule: str):
    return get_adapter(adapter).solve(g, MethodSpec.parse("gnc-tls", gnc_schedule=schedule),
                                      SolveOptions())


CASES = [(2, s, r) for s in (1, 2, 3) for r in (0.1, 0.5)] + [(3, s, 0.1) for s in (1, 2, 3)]


@pytest.mark.parametrize("dim,seed,ratio", CASES)
def test_same_inlier_set_as_the_gtsam_schedule(dim, seed, ratio):
    g = instance(dim, seed, ratio)
    fast, ref = solve("numpy", g, "fast"), solve("numpy", g, "gtsam")
    assert fast.status.value == ref.status.value == "converged"
    assert np.array_equal(fast.weights > 0.5, ref.weights > 0.5)
    assert fast.extra["gnc_outer_iterations"] >= 1


def test_stops_on_binary_weights_only():
    """Every final weight is binary: ``fast`` never ends on a converged cost with weights
    still fractional."""
    w = solve("numpy", instance(2, 1, 0.5), "fast").weights
    assert np.all((w <= 1e-4) | (w >= 1.0 - 1e-4))


@pytest.mark.parametrize("tol", [0.0, -1e-3, 1.0, 2.0])
def test_bad_inner_tolerance_is_a_config_error(tol):
    with pytest.raises(ConfigError, match="gnc_inner_tol"):
        MethodSpec.parse("gnc-tls", gnc_schedule="fast", gnc_inner_tol=tol)


def test_inner_tolerance_is_part_of_the_spec_for_fast_only():
    fast = MethodSpec.parse("gnc-tls", gnc_schedule="fast", gnc_inner_tol=1e-2)
    assert fast.to_dict()["gnc_inner_tol"] == 1e-2
    assert MethodSpec.from_dict(fast.to_dict()) == fast
    assert "gnc_inner_tol" not in MethodSpec.parse("gnc-tls").to_dict()


@pytest.mark.parametrize("lib", ["g2o", "ceres"])
def test_runs_on_other_libraries(lib):
    found = discover()
    if lib not in found or found[lib].obj is None or not found[lib].obj.available().ok:
        pytest.skip(f"{lib} not available")
    g = instance(2, 1, 0.5)
    ours = solve("numpy", g, "fast")
    theirs = solve(lib, g, "fast")
    assert theirs.status.value == "converged", theirs.message
    assert np.array_equal(theirs.weights > 0.5, ours.weights > 0.5)

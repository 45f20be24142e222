"""The NumPy engine's L2 solution is GTSAM's: same problem (GTSAM is fed the measurements
and information rbench loaded, not re-read by gtsam.readG2o), same residual (the log map of
Z^-1 Xi^-1 Xj), same optimum.

Tolerances: costs agree to 1e-6 relative (measured: ~1e-11).  Poses agree to 1e-6 where the
optimum is that well conditioned (sphere2500: 4e-7).  The 2D optima are flat at the 1e-6
level: GTSAM's own LM and GN solutions differ by up to 8e-6 on M3500 while rbench's LM and GN
agree to 1e-7 and reach a lower cost than either GTSAM solution, so there the bound is
twice max(1e-6, GTSAM's LM-GN spread): with the prior gauge (sigma 1e-8) on INTEL our LM
lands 1.42e-6 from GTSAM's LM where GTSAM's own LM and GN are 1.38e-6 apart."""
import numpy as np
import pytest

from adapters.gtsam_backend.solve import solve_least_squares
from adapters.numpy_irls.adapter import NumpyAdapter
from rbench.numerics import lie
from rbench.graph import registry
from rbench.solve.interface import SolveOptions, Status
from rbench.robust.methods import MethodSpec


def tight(algorithm):
    return SolveOptions(algorithm=algorithm, max_iterations=200, rel_cost_tol=1e-14,
                        step_tol=1e-12)


def distance(dim, a, b):
    return float(np.abs(lie.log(dim, lie.between(dim, a, b))).max())


@pytest.mark.parametrize("name", ["M3500", "INTEL-sesync", "sphere2500"])
def test_l2_optimum_equals_gtsam(data_dir, name):
    g = registry.load_dataset(name)
    ours = {a: NumpyAdapter().solve(g, MethodSpec("l2"), tight(a)) for a in ("lm", "gn")}
    ref = {a: solve_least_squares(g, tight(a)) for a in ("lm", "gn")}
    for a in ("lm", "gn"):
        assert ours[a].status is Status.CONVERGED, ours[a].message
        assert ref[a].extra["gauge_error"] < 1e-12
    c_ref = min(r.extra["rbench_cost"] for r in ref.values())
    for r in ours.values():
        assert abs(r.cost - c_ref) <= 1e-6 * c_ref
        assert r.cost <= c_ref * (1 + 1e-12)                   # never a worse optimum
    own_spread = distance(g.dim, ours["lm"].poses, ours["gn"].poses)
    gtsam_spread = distance(g.dim, ref["lm"].poses, ref["gn"].poses)
    assert own_spread < 1e-6
    bound = 2.0 * max(1e-6, gtsam_spread)
    assert distance(g.dim, ours["lm"].poses, ref["lm"].poses) <= bound
    assert distance(g.dim, ours["gn"].poses, ref["lm"].poses) <= bound
    if name == "sphere2500":
        assert distance(g.dim, ours["lm"].poses, ref["lm"].poses) < 1e-6

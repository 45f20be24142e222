"""Each adapter reaches the cost of its library run natively on the same file
(``benchmarks/fairness.py``: GTSAM ``readG2o`` + the examples' prior, g2o
``SparseOptimizer.load`` + a fixed first vertex), clean and with 50 % outliers, 2D and 3D.

Tolerances: g2o's adapter builds the very problem g2o reads (same vertices, edges,
information, fixed vertex, kernel), so the costs are equal to 1e-12.  GTSAM's gauge priors
differ (adapter: isotropic sigma 1e-8; the examples: sigmas 1e-3 / 1e-4 (2D), 1e-3 / 1e-2
(3D)), which changes LM's path at round-off level only: 1e-10 relative after convergence at
``rel_cost_tol=1e-10``.  A different objective (wrong information convention, wrong kernel
threshold, a moved gauge) changes the cost by orders of magnitude more; the last test shows
one such difference being caught.
"""
from __future__ import annotations

import sys
from pathlib import Path

import pytest

from rbench.graph import generators
from rbench.solve.interface import SolveOptions
from rbench.graph.outliers import OutlierSpec, inject

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
fairness = pytest.importorskip("benchmarks.fairness")

pytest.importorskip("gtsam")
pytest.importorskip("g2opy")

OPTS = SolveOptions(rel_cost_tol=1e-10, max_iterations=200)
TOL = {"gtsam": 1e-10, "g2o": 1e-12}


def _graph(dim: int, outliers: bool):
    g = generators.manhattan_2d(n_poses=200, seed=3) if dim == 2 else \
        generators.sphere_3d(n_rings=6, poses_per_ring=8, seed=3)
    return inject(g, OutlierSpec(ratio=0.5, seed=1)) if outliers else g


@pytest.mark.parametrize("library", ["gtsam", "g2o"])
@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("outliers", [False, True], ids=["clean", "50%"])
def test_adapter_cost_equals_native_cost(library, dim, outliers, tmp_path):
    g = _graph(dim, outliers)
    kernel = fairness.KERNELS[library] if outliers else None
    r = fairness.compare(library, g, kernel, OPTS, 1, str(tmp_path))
    assert r["status"] == "converged"
    assert r["cost_rel_diff"] <= TOL[library], r
    assert r["dpose_m"] < 1e-4, r


def test_a_different_objective_is_caught(tmp_path):
    """GTSAM reading the ordinary 3D g2o file (rotation information 4x rbench's) reaches
    another cost: the comparison above would fail if the adapter and the native run did not
    minimise the same objective."""
    from rbench.robust.methods import MethodSpec

    g = _graph(3, False)
    path = tmp_path / "g2o-convention.g2o"
    fairness.write_plain(g, path)
    native = fairness.gtsam_native(path, 3, None, OPTS)
    from rbench.solve.interface import get_adapter

    ours = get_adapter("gtsam").solve(g, MethodSpec("l2"), OPTS)
    assert abs(ours.cost - native.cost) > 1e-3 * native.cost

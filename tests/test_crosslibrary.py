"""Cross-library agreement: the proof that the mapping layer is right.

The same corrupted instance, the same canonical method, every back-end (NumPy, GTSAM, g2o,
Ceres), through :func:`rbench.graph.crosscheck.crosscheck`, which compares each library with the
NumPy engine run in *that library's* residual convention.  Tolerances (measured values in
BENCHMARKS.md / the closing notes of issue 4):

* clean L2, started at the library's own starting point: costs within 1e-9 relative and
  poses within 2e-5 of NumPy's in the same convention.  The optima are flat at the 1e-6
  level (GTSAM's own LM and GN land 8e-6 apart on M3500, see test_numpy_vs_gtsam.py; Ceres'
  LM stops 1.3e-6 m short on the synthetic sphere even at rel_cost_tol 1e-12), so a cold
  start cannot show 1e-6.  Started *at NumPy's optimum*, every library stays within 1e-6
  (it finds no better point): that is the 1e-6 equality of optima.
* robust IRLS kernels (huber, cauchy): each library's solution is a stationary point of the
  NumPy engine's objective in that library's convention: NumPy started there lowers the
  cost by at most 1e-8 relative.  This is what proves the kernel mapping; *which* local
  minimum a solver reaches is path-dependent for these non-convex pose-graph objectives:
  measured on INTEL-sesync at 10 %, Huber's solutions of GTSAM, g2o and NumPy are three
  different stationary points (costs 21978 / 19798 (g2o convention) / 21948; 7 and 24 loop
  closures classified differently), while Ceres reaches NumPy's.  Cauchy reaches the same
  inlier set everywhere measured, which is also asserted.
* GNC-TLS (GTSAM's schedule everywhere): the same inlier set, and the aligned ATE between
  the library and NumPy at most 1 % of the ATE that plain L2 gets on the corrupted graph
  (what "the same solution" has to mean against what outliers do).
"""
import dataclasses

import pytest

from rbench.graph import metrics, registry
from rbench.solve.interface import SolveOptions, Status, discover, get_adapter
from rbench.api import crosscheck
from rbench.graph.crosscheck import pose_difference
from rbench.solve.driver import own_residual
from rbench.robust.methods import MethodSpec
from rbench.graph.outliers import OutlierSpec, inject

LIBRARIES = ("gtsam", "g2o", "ceres")
ROBUST = ("huber", "cauchy", "gnc-tls")


COLD_POSE_TOL = 2e-5
WARM_POSE_TOL = 1e-6


def available():
    found = discover()
    return [a for a in LIBRARIES if a in found and found[a].obj is not None
            and found[a].obj.available().ok]


def check(name, spec, methods=("l2",) + ROBUST, same_minimum=("cauchy", "gnc-tls")):
    libs = available()
    assert "gtsam" in libs and "g2o" in libs, f"libraries missing: {libs}"
    clean = registry.load_dataset(name)
    corrupted = inject(clean, spec)
    rows = crosscheck(name, spec, methods, libs, with_poses=True)
    by = {(r.record.method, r.record.adapter): r for r in rows if r.record.adapter != "numpy"}
    numpy = get_adapter("numpy")
    tight = SolveOptions(rel_cost_tol=1e-12, max_iterations=500)
    if "l2" in methods:
        for lib in libs:
            r = by[("l2", lib)]
            assert r.record.status in ("converged",), r
            assert r.dpose_m <= COLD_POSE_TOL, r
            assert abs(r.cost_rel) <= 1e-9, r
            assert r.flag is None and r.disagreement() is None, r
            a = get_adapter(lib)
            opts = dataclasses.replace(tight, residual=own_residual(a))
            ours = numpy.solve(clean, MethodSpec("l2"), opts)
            warm = a.solve(clean.replace(poses=ours.poses), MethodSpec("l2"), opts)
            dt, _ = pose_difference(clean.dim, warm.poses, ours.poses)
            assert dt <= WARM_POSE_TOL, (lib, dt)
    l2_bad = numpy.solve(corrupted, MethodSpec("l2"), SolveOptions())
    clean_l2 = numpy.solve(clean, MethodSpec("l2"), SolveOptions())
    scale = metrics.ate(clean.dim, l2_bad.poses, clean_l2.poses).trans_rmse_m
    assert scale > 0
    for m in methods:
        if m == "l2":
            continue
        method = MethodSpec.parse(m)
        for lib in libs:
            r = by[(m, lib)]
            if r.record.status == "unsupported":
                continue
            assert r.record.status == "converged", r
            if method.strategy == "irls":
                opts = dataclasses.replace(tight, residual=r.residual)
                again = numpy.solve(corrupted.replace(poses=r.poses), method, opts)
                assert again.cost >= r.record.cost * (1.0 - 1e-8), (lib, m, r.record.cost,
                                                                   again.cost)
            if m in same_minimum:
                assert r.inliers_differ == 0, r
                assert r.ate_between_m <= 0.01 * scale, (r, scale)
                assert r.flag is None, r.disagreement()
    return rows


def test_a_solver_stopped_at_another_cost_is_flagged():
    """:func:`rbench.graph.crosscheck.compare` flags a run that ends at another cost than
    its baseline from the same start on the same objective and words it: ``cost`` where
    both converged (different minima), ``unfinished`` where one was stopped (here: the same
    NumPy solve cut short after 2 iterations: not a minimum, so not "different minima");
    the converged run against itself is not flagged."""
    from rbench.graph.crosscheck import COST_RTOL, compare, flag, flag_text

    g = inject(registry.load_dataset("manhattan2d-1k"), OutlierSpec(ratio=0.1, seed=1))
    numpy, m = get_adapter("numpy"), MethodSpec.parse("cauchy")
    done = numpy.solve(g, m, SolveOptions(rel_cost_tol=1e-12, max_iterations=500))
    cut = numpy.solve(g, m, SolveOptions(max_iterations=2))
    assert done.status is Status.CONVERGED and cut.status is Status.MAX_ITERATIONS
    assert compare(g, done, done, done)["flag"] is None
    out = compare(g, cut, done, done)
    assert out["cost_rel"] > COST_RTOL and out["flag"] == "unfinished"
    text = flag_text("cauchy", "numpy-cut", "numpy (log)", cut.cost, done.cost,
                     out["cost_rel"], out["flag"], ("max-iterations", "converged"))
    assert "not both converged (numpy-cut max-iterations, numpy (log) converged)" in text
    assert "different minima" not in text
    other = dataclasses.replace(cut, status=Status.CONVERGED)     # as if a minimum
    out = compare(g, other, done, done)
    assert out["flag"] == "cost"
    text = flag_text("cauchy", "numpy-cut", "numpy (log)", cut.cost, done.cost,
                     out["cost_rel"], out["flag"])
    assert "different minima" in text and "numpy (log)'s is lower" in text
    assert flag(0.0, 3) == "inliers" and flag(float("nan"), 0) == "cost"
    assert flag(0.0, 3, finished=False) == "unfinished"
    assert flag(0.5 * COST_RTOL, 0) is None and flag(0.5 * COST_RTOL, 0, False) is None


def test_gnc_parted_at_its_first_solve_is_flagged_as_such():
    """Two runs of the reference GNC whose first solve (least squares, every weight 1)
    ended at different costs are flagged ``first-solve``, not ``cost``: here the same NumPy
    loop with every inner solve held to 2 LM iterations, against tight inner solves (both
    loops end "converged" by GNC's own test).  Runs whose first solves agree keep their
    flag; a method without a first solve has no ``first_cost_rel``."""
    from rbench.graph.crosscheck import compare, flag, flag_text

    g = inject(registry.load_dataset("manhattan2d-1k"), OutlierSpec(ratio=0.3, seed=1))
    numpy, m = get_adapter("numpy"), MethodSpec.parse("gnc-tls")
    tight = numpy.solve(g, m, SolveOptions(rel_cost_tol=1e-12, max_iterations=500))
    short = numpy.solve(g, m, SolveOptions(max_iterations=2))
    assert tight.status is short.status is Status.CONVERGED
    assert tight.extra["gnc_first_iterations"] > 2
    assert short.extra["gnc_first_iterations"] == 2
    out = compare(g, short, tight, tight)
    assert abs(out["first_cost_rel"]) > 1e-3 and out["flag"] == "first-solve"
    assert compare(g, tight, tight, tight)["first_cost_rel"] == 0.0
    text = flag_text("gnc-tls", "numpy-short", "numpy (log)", short.cost, tight.cost,
                     out["cost_rel"], out["flag"], first_cost_rel=out["first_cost_rel"])
    assert "first solve" in text and "not the mapping" in text
    cauchy = numpy.solve(g, MethodSpec.parse("cauchy"), SolveOptions())
    assert "first_cost_rel" not in compare(g, cauchy, cauchy, cauchy)
    assert flag(0.1, 3, True, 0.0) == "cost" and flag(0.0, 3, True, 1e-9) == "inliers"
    assert flag(0.1, 0, False, 0.2) == "unfinished" and flag(0.0, 0, True, 0.2) is None


def test_synthetic_default_instance():
    check("manhattan2d-1k", OutlierSpec(ratio=0.1, seed=1))


def test_synthetic_3d_instance():
    check("synthetic:sphere3d?rings=10&per_ring=20&seed=2", OutlierSpec(ratio=0.1, seed=1))


@pytest.mark.slow
def test_intel_at_10_percent(data_dir):
    check("INTEL-sesync", OutlierSpec(ratio=0.1, seed=1))


@pytest.mark.slow
@pytest.mark.parametrize("name", ["M3500", "sphere2500"])
def test_m3500_and_sphere2500_at_10_percent(name, data_dir):
    """L2 and Cauchy only: Huber does not converge within 500 LM iterations on M3500 at
    10 % in any library (ATE ~20 m), and GNC-TLS with GTSAM's schedule takes 275 s for the
    four back-ends on M3500 (measured; BENCHMARKS.md gives the comparison)."""
    check(name, OutlierSpec(ratio=0.1, seed=1), methods=("l2", "cauchy"))


def test_a_flagged_row_says_so_in_one_line():
    """:meth:`rbench.api.CrosscheckRow.disagreement` words the flag for ``rbench
    crosscheck``'s ``disagrees:`` lines (None when the row agrees)."""
    from rbench import api

    rec = api.run(api.RunSpec(method=MethodSpec.parse("huber"))).record
    row = api.CrosscheckRow(rec, "log", "numpy (log)", cost_rel=0.05, flag="cost",
                            base_cost=rec.cost / 1.05)
    text = row.disagreement()
    assert text.startswith("huber on numpy: cost ") and "numpy (log)'s is lower" in text
    assert api.CrosscheckRow(rec, "log", "numpy (log)", flag=None).disagreement() is None
    inl = api.CrosscheckRow(rec, "log", "numpy (log)", cost_rel=0.0, flag="inliers",
                            base_cost=rec.cost, inliers_differ=3).disagreement()
    assert "classified differently" in inl

"""The Ceres back-end: rbench's C++ helper (``make ceres``) behind ``--adapter ceres``.

The tests need the helper.  When it is not built they skip -- except with
RBENCH_REQUIRE_CERES=1 (``.ci/run`` sets it), where a missing helper is a failure, as a
missing data folder is with RBENCH_REQUIRE_DATA=1 (tests/conftest.py).
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np
import pytest

from adapters.ceres_backend.adapter import (HELPER_ENV, HELPER_VERSION, NOT_BUILT, CeresAdapter,
                                            base_spec, helper_path)
from rbench.numerics import lie
from rbench.graph import metrics, registry
from rbench.solve.interface import AdapterUnavailable, SolveOptions, Status, get_adapter
from rbench.errors import ConfigError, RbenchError
from rbench.graph.generators import generate
from rbench.graph.io import parametrization, writer
from rbench.robust.kernels import KERNELS, make_kernel
from rbench.robust.mapping import map_kernel
from rbench.robust.methods import MethodSpec
from rbench.graph.model import PoseGraph
from rbench.graph.outliers import OutlierSpec, inject


def _require() -> bool:
    return os.environ.get("RBENCH_REQUIRE_CERES") == "1"


@pytest.fixture(scope="module")
def helper() -> str:
    av = CeresAdapter().available()
    if not av.ok:
        if _require():
            pytest.fail(f"RBENCH_REQUIRE_CERES=1 but {av.reason}")
        pytest.skip(av.reason)
    return str(helper_path())


@pytest.fixture(scope="module")
def ceres(helper) -> CeresAdapter:
    return CeresAdapter()


@pytest.fixture(scope="module")
def numpy_adapter():
    return get_adapter("numpy")


@pytest.fixture(scope="module")
def g2d() -> PoseGraph:
    return registry.load_dataset("manhattan2d-1k")


@pytest.fixture(scope="module")
def g3d() -> PoseGraph:
    return registry.load_dataset("sphere3d-2500")


def _eval_loss(helper: str, name: str, args, s: np.ndarray) -> np.ndarray:
    cmd = [helper, "--eval-loss", name, *[repr(float(a)) for a in args], "--",
           *[repr(float(v)) for v in s]]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=60, check=True)
    out = np.array([[float(t) for t in line.split()] for line in p.stdout.splitlines()])
    assert out.shape == (len(s), 3)
    return out.T


def _run_helper(helper: str, tmp_path, graph_text: str, spec: dict | str):
    gpath, spath, opath = tmp_path / "g.g2o", tmp_path / "spec.json", tmp_path / "out.json"
    gpath.write_text(graph_text)
    spath.write_text(spec if isinstance(spec, str) else json.dumps(spec))
    p = subprocess.run([helper, str(gpath), str(spath), str(opath)], capture_output=True,
                       text=True, timeout=60)
    out = json.loads(opath.read_text()) if p.returncode == 0 else None
    return p, out, gpath, spath


def _max_rot_diff(dim: int, a: np.ndarray, b: np.ndarray) -> float:
    if dim == 2:
        return float(np.max(np.abs(lie.wrap_angle(a[:, 2] - b[:, 2]))))
    return float(np.max(np.linalg.norm(lie.log(3, lie.between(3, a, b))[:, 3:], axis=1)))


def _max_trans_diff(dim: int, a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.linalg.norm(a[:, :dim] - b[:, :dim], axis=1)))


# ---------------------------------------------------------------------------- (a) losses
# thresholds != 1 so that a k / k² mix-up cannot pass (docs/kernel-conventions.md §3)
LOSS_CASES = {
    "l2": (None, {}),
    "huber": (1.5, {}),
    "cauchy": (1.2, {}),
    "geman-mcclure": (1.7, {}),
    "tukey": (3.0, {}),
    "welsch": (2.2, {}),
    "fair": (1.3, {}),
    "pseudo-huber": (1.1, {}),
    "dcs": (2.0, {}),
    "tls": (2.5, {}),
    "l2-deadzone": (0.8, {}),
    "arctan": (1.6, {}),
    "tolerant": (2.0, {"beta": 0.7}),
}


def _any_kernel(name: str):
    if name in LOSS_CASES:
        thr, params = LOSS_CASES[name]
        return make_kernel(name, thr, **params)
    return make_kernel(name, 1.5, **{p: 0.5 for p in KERNELS[name].extra_params})


def test_loss_cases_cover_every_kernel_ceres_supports():
    """A kernel the mapping newly marks supported for Ceres must be added above."""
    supported = {n for n in KERNELS if map_kernel(_any_kernel(n), "ceres").supported}
    assert supported == set(LOSS_CASES)


@pytest.mark.parametrize("name", sorted(LOSS_CASES))
def test_loss_matches_canonical_kernel(helper, name):
    thr, params = LOSS_CASES[name]
    kernel = make_kernel(name, thr, **params)
    m = map_kernel(kernel, "ceres")
    assert m.supported
    x = np.linspace(0.0, 20.0, 2001)
    if name == "tls":   # the weight jumps at cbar: checked exactly below
        x = x[np.abs(x - kernel.threshold) > 1e-9]
    s = x * x
    rho = _eval_loss(helper, m.name, m.args, s)
    ref = kernel.rho(s)
    np.testing.assert_allclose(rho[1], kernel.weight(x), rtol=0, atol=1e-12)
    np.testing.assert_allclose(rho[0], ref[0], rtol=1e-12, atol=1e-12)
    # rho'' (Ceres' Hessian correction uses it): relative, away from s = 0 where fair's
    # is singular (both evaluate it at max(u, DBL_MIN), but 1/sqrt of it is ~1e154)
    pos = s > 0
    np.testing.assert_allclose(rho[2][pos], ref[2][pos], rtol=1e-9, atol=1e-12)


def test_tls_boundary_is_inclusive(helper):
    cbar = 2.5
    x = np.array([cbar, np.nextafter(cbar, np.inf), np.nextafter(cbar, 0.0)])
    rho = _eval_loss(helper, "tls", [cbar], x * x)
    assert list(rho[1]) == [1.0, 0.0, 1.0]
    np.testing.assert_array_equal(rho[1], make_kernel("tls", cbar).weight(x))


def test_eval_loss_rejects_bad_input(helper):
    for args in (["bogus", "1", "--", "1"], ["huber", "--", "1"], ["huber", "-1", "--", "1"],
                 ["huber", "1", "1"], ["huber", "1", "--", "-2"]):
        p = subprocess.run([helper, "--eval-loss", *args], capture_output=True, text=True,
                           timeout=30)
        assert p.returncode == 2, args
        assert len(p.stderr.strip().splitlines()) == 1 and p.stderr.startswith("rbench_ceres:")


# ---------------------------------------------------------------------- residual convention
@pytest.mark.parametrize("dim", [2, 3])
def test_residual_conventions(helper, tmp_path, g2d, g3d, dim):
    """The helper's initial cost is the g2o error with the file's information, or rbench's
    Log residual with rbench's information, to rounding."""
    g = g2d if dim == 2 else g3d
    rel = lie.between(dim, g.measurements, lie.between(dim, g.poses[g.edge_i], g.poses[g.edge_j]))
    if dim == 2:
        r = rel.copy()
        r[:, 2] = lie.wrap_angle(r[:, 2])
    else:
        q = lie.quat_normalize(rel[:, 3:])
        r = np.concatenate([rel[:, :3], q[:, :3]], axis=1)
    info = parametrization.from_tangent(g.information, dim, "g2o")
    want = {"g2o": 0.5 * np.einsum("ei,eij,ej->", r, info, r),
            "log": 0.5 * float(np.sum(g.mahalanobis_sq()))}
    for residual, cost in want.items():
        spec = {"loss": {"name": "trivial"}, "residual": residual,
                "solver": {"max_iterations": 1}}
        p, out, _, _ = _run_helper(helper, tmp_path, writer.dumps(g), spec)
        assert p.returncode == 0, p.stderr
        assert out["residual"] == residual
        assert out["initial_cost"] == pytest.approx(cost, rel=1e-11)


# ------------------------------------------------------------------------- (b) clean L2
# Ceres' LM converges slowly in the tail: at function_tolerance 1e-14 it stops 6e-14
# (relative cost) above the optimum, 6e-6 m away on sphere3d-2500; at 1e-15, 8.7e-8 m.
TIGHT = dict(rel_cost_tol=1e-15, step_tol=1e-15, max_iterations=500)


def _numpy_or_skip(numpy_adapter, g, residual):
    try:
        return numpy_adapter.solve(g, MethodSpec("l2"), SolveOptions(**TIGHT, residual=residual))
    except ConfigError as exc:                     # the NumPy engine lacks that convention
        pytest.skip(f"NumPy engine: {exc}")


@pytest.mark.parametrize("which", ["2d", "3d"])
def test_clean_l2_matches_numpy(ceres, numpy_adapter, g2d, g3d, which):
    """g2o's residual convention (g2o's error with the file's information) in both engines;
    rbench's Log residual, the adapter's default, is the adapter contract's clean-optimum
    check (tests/test_adapter_contract.py; measured here 2.4e-8 / 8.7e-8 m in 2D / 3D).
    Started at NumPy's optimum Ceres stays there (measured <= 1.1e-8 m: both are stationary
    points of one cost); from the file's poses both reach it to 1e-5 (measured 7.4e-6 m in
    3D: sphere3d's optimum is flat at that level -- NumPy restarted from Ceres' estimate
    moves 2.3e-6 m for a cost change of 1e-15 relative)."""
    g, residual = (g2d if which == "2d" else g3d), "g2o"
    rn = _numpy_or_skip(numpy_adapter, g, residual)
    rc = ceres.solve(g, MethodSpec("l2"), SolveOptions(**TIGHT, residual=residual))
    assert rc.status is Status.CONVERGED, rc.message
    assert rc.extra["residual"] == residual
    assert _max_trans_diff(g.dim, rc.poses, rn.poses) < 1e-5
    assert _max_rot_diff(g.dim, rc.poses, rn.poses) < 1e-6
    assert rc.cost == pytest.approx(rn.cost, rel=1e-12)
    np.testing.assert_array_equal(rc.poses[0], g.poses[0])       # the gauge: vertex 0 fixed
    np.testing.assert_array_equal(rc.weights, np.ones(g.n_edges))
    assert rc.iterations > 0 and 0 < rc.solver_time_s <= rc.extra["total_time_s"]
    warm = ceres.solve(g.replace(poses=rn.poses), MethodSpec("l2"),
                       SolveOptions(**TIGHT, residual=residual))
    assert _max_trans_diff(g.dim, warm.poses, rn.poses) < 1e-7
    assert _max_rot_diff(g.dim, warm.poses, rn.poses) < 1e-8


def test_g2o_and_log_optima_are_close(ceres, g3d):
    """The two conventions are different objectives with the same first-order statistics:
    optima within 1 mm / 1e-4 rad on sphere3d-2500 (measured 9.7e-5 m, 7.1e-6 rad)."""
    a = ceres.solve(g3d, MethodSpec("l2"), SolveOptions(**TIGHT, residual="log"))
    b = ceres.solve(g3d, MethodSpec("l2"), SolveOptions(**TIGHT, residual="g2o"))
    assert 0 < _max_trans_diff(3, a.poses, b.poses) < 1e-3
    assert _max_rot_diff(3, a.poses, b.poses) < 1e-4


def test_initial_ground_truth(ceres, g2d):
    """initial="ground-truth" starts there: one iteration stays nearer the ground truth
    than the file's (odometry-chained) poses are."""
    r = ceres.solve(g2d, MethodSpec("l2"), SolveOptions(initial="ground-truth",
                                                        max_iterations=1))
    assert _max_trans_diff(2, r.poses, g2d.ground_truth) < \
        _max_trans_diff(2, g2d.poses, g2d.ground_truth)


# -------------------------------------------------------------- (c) robust and GNC vs NumPy
def _inliers(w: np.ndarray, mask: np.ndarray) -> np.ndarray:
    return w[mask] > 0.5


@pytest.mark.parametrize("meth,ratio", [("huber", 0.1), ("gnc-tls", 0.5)])
def test_robust_matches_numpy_inlier_set(ceres, numpy_adapter, g2d, meth, ratio):
    g = inject(g2d, OutlierSpec(ratio=ratio, seed=1))
    m = MethodSpec.parse(meth)
    rn = numpy_adapter.solve(g, m, SolveOptions())
    rc = ceres.solve(g, m, SolveOptions())
    assert rc.status is Status.CONVERGED, rc.message
    np.testing.assert_array_equal(_inliers(rc.weights, g.loop_mask),
                                  _inliers(rn.weights, g.loop_mask))
    assert np.all(rc.weights[~g.loop_mask] == 1.0)      # odometry: not robustified
    if meth == "gnc-tls":
        assert set(np.unique(rc.weights)) <= {0.0, 1.0}
        assert rc.extra["gnc_outer_iterations"] == rn.extra["gnc_outer_iterations"]
        # measured 1.3e-2 m: the 3-step restart schedule leaves both short of the optimum
        assert _max_trans_diff(2, rc.poses, rn.poses) < 0.1
    else:
        # IRLS weights are the loss's rho'(s) at the final residual
        x = np.sqrt(g.mahalanobis_sq(rc.poses))
        np.testing.assert_allclose(rc.weights[g.loop_mask],
                                   m.make_kernel(3).weight(x)[g.loop_mask], atol=1e-9)


def test_gnc_gm_and_schedules_run(ceres, numpy_adapter, g2d):
    """rbench.robust.gnc.run drives both back-ends, so every schedule is the same algorithm."""
    g = inject(g2d, OutlierSpec(ratio=0.5, seed=1))
    for meth, sched in [("gnc-gm", "restart"), ("gnc-tls", "warm"), ("gnc-tls", "gtsam")]:
        m = MethodSpec.parse(meth, gnc_schedule=sched)
        rc = ceres.solve(g, m, SolveOptions())
        rn = numpy_adapter.solve(g, m, SolveOptions())
        assert rc.status is Status.CONVERGED and rc.extra["gnc_schedule"] == sched
        # measured: 0 disagreements for all three
        assert rc.extra["solves"] > rc.extra["gnc_outer_iterations"] > 0
        assert np.count_nonzero(_inliers(rc.weights, g.loop_mask) !=
                                _inliers(rn.weights, g.loop_mask)) <= 2


@pytest.mark.parametrize("dim", [2, 3])
def test_gnc_gtsam_schedule_is_numpys(ceres, numpy_adapter, dim):
    """The gtsam schedule on Ceres is rbench.robust.gnc.run_gtsam's loop around Ceres' LM (the
    persistent helper's inner solves): the same outer iterations and inlier set as the NumPy engine's (measured on
    10 instances: equal, poses within 6e-4 -- Ceres' LM stops elsewhere on the flat
    optimum)."""
    g = (generate("manhattan2d", n_poses=100, seed=3) if dim == 2
         else generate("sphere3d", n_rings=5, poses_per_ring=10, seed=1))
    g = inject(g, OutlierSpec(ratio=0.2, seed=3))
    m = MethodSpec.parse("gnc-tls", gnc_schedule="gtsam")
    rc = ceres.solve(g, m, SolveOptions())
    rn = numpy_adapter.solve(g, m, SolveOptions())
    assert rc.status is Status.CONVERGED and rc.extra["gnc_schedule"] == "gtsam"
    assert rc.extra["gnc_outer_iterations"] == rn.extra["gnc_outer_iterations"]
    np.testing.assert_array_equal(rc.weights > 0.5, rn.weights > 0.5)


def test_gnc_without_outliers_is_least_squares(ceres, g2d):
    """Every residual below c̄ at the start: GNC-TLS is plain least squares, weights 1."""
    r = ceres.solve(g2d, MethodSpec.parse("gnc-tls", threshold=1e3), SolveOptions())
    assert r.extra["gnc_outer_iterations"] == 0
    np.testing.assert_array_equal(r.weights, np.ones(g2d.n_edges))


@pytest.mark.parametrize("meth", ["adaptive-barron", "gnc-barron"])
def test_adaptive_matches_numpy_and_rejects_the_outliers(ceres, numpy_adapter, g2d, meth):
    """rbench.robust.adaptive.run around the persistent helper: NumPy's final α and weights
    (weight > ½ the same), the injected loop closures rejected."""
    g = inject(g2d, OutlierSpec(ratio=0.5, seed=1))
    m = MethodSpec.parse(meth)
    rc = ceres.solve(g, m, SolveOptions())
    rn = numpy_adapter.solve(g, m, SolveOptions())
    assert rc.status is Status.CONVERGED, rc.message
    assert rc.extra["alpha_final"] == rn.extra["alpha_final"]
    inl = _inliers(rc.weights, g.loop_mask)
    # measured: 0 disagreements with NumPy for both
    assert np.count_nonzero(inl != _inliers(rn.weights, g.loop_mask)) <= 2
    outlier = g.is_outlier[g.loop_mask]
    assert np.count_nonzero(inl & outlier) <= 0.02 * np.count_nonzero(outlier)
    # inliers of 1-2σ get weights below ½ at α ≈ −8 on both back-ends, and the capped
    # inner solves stop short of the optimum (poses 0.18 m apart): compare the errors
    # (measured: ATE 3.818 vs 3.805 m adaptive-barron, 2.196 vs 2.190 m gnc-barron)
    ate_c, ate_n = (metrics.ate(2, r.poses, g.ground_truth).trans_rmse_m for r in (rc, rn))
    assert abs(ate_c - ate_n) <= 0.05 * ate_n


@pytest.mark.parametrize("residual", ["log", "g2o"])
def test_serve_evaluates_the_residual_it_minimises(helper, tmp_path, g3d, residual):
    """``--serve``: x² at the poses sent, in ``options.residual``'s convention; a zero
    weight takes an edge out of the solve (its x² is still reported)."""
    from adapters.ceres_backend import serve

    g = g3d
    spec = base_spec(g, g.loop_mask, SolveOptions(residual=residual))
    writer.write(g, tmp_path / "g.g2o", "g2o")
    (tmp_path / "s.json").write_text(json.dumps(spec))
    srv = serve.Server(helper_path(), tmp_path / "g.g2o", tmp_path / "s.json", g.ids,
                       g.n_edges, 7, None)
    try:
        x2 = srv.request(serve.EVALUATE, g.poses).x2
        if residual == "log":
            np.testing.assert_allclose(x2, g.mahalanobis_sq(), rtol=1e-9, atol=1e-12)
        else:
            from adapters.g2o_backend.graph import x2 as g2o_x2

            info = parametrization.from_tangent(g.information, 3, "g2o")
            np.testing.assert_allclose(x2, g2o_x2(g, info, g.poses), rtol=1e-9, atol=1e-12)
        w = np.ones(g.n_edges)
        w[g.loop_mask] = 0.0                        # odometry only: a chain, cost 0
        r = srv.request(serve.SOLVE, g.poses, w)
        assert r.status is Status.CONVERGED and r.cost < 1e-12 * x2.sum()
        assert np.all(r.x2[g.loop_mask] > 0) and srv.solves == 1
    finally:
        srv.close()


def _dying_helper(tmp_path, helper: str, n_bytes: int) -> str:
    """The real helper, whose stdin ends after ``n_bytes``: it dies mid-conversation."""
    return _fake_helper(tmp_path, f'dd bs=4096 iflag=count_bytes count={n_bytes} status=none'
                        f' | exec {helper} "$@"')


def test_helper_dying_mid_conversation_raises_with_stderr(helper, tmp_path, g2d):
    g = inject(g2d, OutlierSpec(ratio=0.5, seed=1))
    request = 16 + 8 * (g.poses.size + g.n_edges)
    exe = _dying_helper(tmp_path, helper, int(2.5 * request))   # 2 requests, then half one
    with pytest.raises(RbenchError, match="exited with status 2: .*request truncated"):
        CeresAdapter(helper=exe, grace_s=5.0).solve(g, MethodSpec.parse("gnc-tls"),
                                                     SolveOptions(timeout_s=300))


def test_serve_helper_answering_garbage_raises(tmp_path, g2d):
    exe = _fake_helper(tmp_path, 'echo "rbench_ceres: warming up" >&2; '
                                 'echo "this is no start-up announcement"; sleep 300')
    with pytest.raises(RbenchError, match="malformed start-up announcement b'this'.*warming"):
        CeresAdapter(helper=exe, grace_s=5.0).solve(g2d, MethodSpec.parse("gnc-tls"),
                                                     SolveOptions(timeout_s=300))


def test_timeout_holds_across_the_inner_solves(ceres, g2d):
    """The deadline spans the whole outer loop: GNC stops early with TIMEOUT (judged by the
    inner solves done, never by wall time)."""
    g = inject(g2d, OutlierSpec(ratio=0.5, seed=1))
    m = MethodSpec.parse("gnc-gm")
    full = ceres.solve(g, m, SolveOptions())
    short = ceres.solve(g, m, SolveOptions(timeout_s=0.25 * full.extra["total_time_s"]))
    assert full.status is Status.CONVERGED
    assert short.status is Status.TIMEOUT, short.message
    assert short.extra["solves"] < full.extra["solves"]


def test_hanging_serve_helper_is_killed(tmp_path, g2d):
    exe = _fake_helper(tmp_path, "sleep 300 & sleep 300")
    r = CeresAdapter(helper=exe, grace_s=0.5).solve(g2d, MethodSpec.parse("gnc-tls"),
                                                     SolveOptions(timeout_s=0.2))
    assert r.status is Status.TIMEOUT and "killed" in r.message
    np.testing.assert_array_equal(r.poses, g2d.poses)


# ---------------------------------------------------------------------- (d) failure handling
VERTS = "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\nVERTEX_SE2 2 2 0 0\n"
EDGE = "EDGE_SE2 {} {} 1 0 0 1 0 0 1 0 1\n"
GOOD = VERTS + EDGE.format(0, 1) + EDGE.format(1, 2)


def test_tiny_graph_solves(helper, tmp_path):
    p, out, _, _ = _run_helper(helper, tmp_path, GOOD, {"loss": {"name": "trivial"}})
    assert p.returncode == 0, p.stderr
    assert out["status"] == "converged" and out["ids"] == [0, 1, 2]
    np.testing.assert_allclose(out["poses"], [[0, 0, 0], [1, 0, 0], [2, 0, 0]], atol=1e-12)


@pytest.mark.parametrize("text,line,words", [
    (VERTS + "EDGE_SE2 0 1 1 0 zero 1 0 0 1 0 1\n", 4, "not a number"),
    (VERTS + "EDGE_SE2 0 1 1 0 0 1 0 0 1 0\n", 4, "needs 11 fields"),
    ("# comment\n\n" + VERTS + "VERTEX_XYZ 3 0 0 0\n", 6, "unsupported tag"),
    (VERTS + EDGE.format(0, 7), 4, "vertex 7"),
    (VERTS + "EDGE_SE2 0 1 1 0 0 1 0 0 -1 0 1\n", 4, "not positive definite"),
    (VERTS + "VERTEX_SE2 1 0 0 0\n", 4, "defined twice"),
    (VERTS + "EDGE_SE3:QUAT 0 1 " + "0 " * 6 + "1" + " 1" * 21 + "\n", 4, "mixed"),
    (VERTS + EDGE.format(1, 1), 4, "itself"),
    (VERTS + "EDGE_SE2 0 1 1 0 nan 1 0 0 1 0 1\n", 4, "not finite"),
])
def test_malformed_graph_names_file_and_line(helper, tmp_path, text, line, words):
    p, _, gpath, _ = _run_helper(helper, tmp_path, text, {"loss": {"name": "trivial"}})
    assert p.returncode == 2
    msg = p.stderr.strip()
    assert len(msg.splitlines()) == 1
    assert msg.startswith(f"rbench_ceres: {gpath}:{line}: ") and words in msg, msg


@pytest.mark.parametrize("spec,words", [
    ("{not json", "not valid JSON"),
    ({"loss": {"name": "huberr", "args": [1]}}, "unknown loss 'huberr'"),
    ({"loss": {"name": "huber", "args": []}}, "takes 1 argument"),
    ({"loss": {"name": "trivial"}, "robust": [5]}, "robust edge index 5"),
    ({"loss": {"name": "trivial"}, "fixed": [9]}, "fixed vertex id 9"),
    ({"loss": {"name": "trivial"}, "solvr": {}}, "unknown key 'solvr'"),
    ({"loss": {"name": "trivial"}, "strategy": "gnc"}, "'strategy' must be one of irls, sc"),
    ({"loss": {"name": "trivial"}, "solver": {"algorithm": "gn"}}, "solver.algorithm"),
])
def test_malformed_spec_is_a_clear_error(helper, tmp_path, spec, words):
    p, _, _, spath = _run_helper(helper, tmp_path, GOOD, spec)
    assert p.returncode == 2
    msg = p.stderr.strip()
    assert len(msg.splitlines()) == 1 and words in msg, msg


def _fake_helper(tmp_path, body: str) -> str:
    exe = tmp_path / "fake_rbench_ceres"
    exe.write_text("#!/bin/sh\n" + body + "\n")
    exe.chmod(0o755)
    return str(exe)


def test_hanging_helper_is_killed(tmp_path, g2d):
    exe = _fake_helper(tmp_path, 'case "$1" in --version) echo "rbench_ceres '
                                 f'{HELPER_VERSION} ceres 2.1.0";;'
                                 ' *) sleep 300;; esac')
    a = CeresAdapter(helper=exe, grace_s=0.5)
    assert a.available().ok
    t0 = time.perf_counter()
    r = a.solve(g2d, MethodSpec("l2"), SolveOptions(timeout_s=0.2))
    assert time.perf_counter() - t0 < 20
    assert r.status is Status.TIMEOUT and "killed" in r.message
    np.testing.assert_array_equal(r.poses, g2d.poses)


def test_hanging_helper_with_a_child_is_killed(tmp_path, g2d):
    """A child holding the pipes open must not keep the adapter waiting."""
    exe = _fake_helper(tmp_path, "sleep 300 & sleep 300")
    t0 = time.perf_counter()
    r = CeresAdapter(helper=exe, grace_s=0.5).solve(g2d, MethodSpec("l2"),
                                                     SolveOptions(timeout_s=0.2))
    assert time.perf_counter() - t0 < 20 and r.status is Status.TIMEOUT


@pytest.mark.parametrize("body,words", [
    ("kill -9 $$", "killed by signal 9"),
    ('echo "rbench_ceres: boom" >&2; exit 1', "boom"),
    ('echo "{}" > "$3"', "malformed"),
    ('echo "not json" > "$3"', "no readable result"),
    ("exit 0", "no readable result"),
])
def test_crashing_helper_raises_with_stderr(tmp_path, g2d, body, words):
    exe = _fake_helper(tmp_path, body)
    with pytest.raises(RbenchError, match=words):
        CeresAdapter(helper=exe).solve(g2d, MethodSpec("l2"), SolveOptions())


def test_missing_helper_is_unavailable(tmp_path, monkeypatch):
    av = CeresAdapter(helper=tmp_path / "nope").available()
    assert not av.ok and av.reason.startswith(NOT_BUILT)
    monkeypatch.setenv(HELPER_ENV, str(tmp_path / "nope"))
    av = CeresAdapter().available()
    assert not av.ok and av.reason.startswith(NOT_BUILT) and HELPER_ENV in av.reason
    with pytest.raises(AdapterUnavailable, match="make ceres"):
        get_adapter("ceres")


def test_helper_of_another_interface_is_unavailable(tmp_path):
    """A stale build (interface 1: no --serve) says to rebuild, before any solve."""
    exe = _fake_helper(tmp_path, 'echo "rbench_ceres 1 ceres 2.1.0"')
    av = CeresAdapter(helper=exe).available()
    assert not av.ok and "interface 1" in av.reason and "make ceres" in av.reason


def test_refusals(ceres, g2d):
    """(Unsupported methods: the adapter contract.)"""
    with pytest.raises(ConfigError, match="Gauss-Newton"):
        ceres.solve(g2d, MethodSpec("l2"), SolveOptions(algorithm="gn"))
    prior = PoseGraph.build(2, [0, 1], np.zeros((2, 3)), [0, 0], [0, 1], np.zeros((2, 3)),
                            np.tile(np.eye(3), (2, 1, 1)))
    with pytest.raises(ConfigError, match="prior"):
        ceres.solve(prior, MethodSpec("l2"), SolveOptions())


# ------------------------------------------------------------------ (e) nothing outlives a run
# Every process a run starts carries MARK=<token> in its environment (set in the environment of
# the sweep or `rbench run` started here, or of this process for the in-process tests), so the
# scan of /proc finds them all: the sweep's fork server, holders and runs, the helpers and what
# they started.  TMPDIR points at an empty folder, so the folder check is exact.
MARK = "RBENCH_TEST_LIFETIME"
SLEEPER = (f'case "$1" in --version) echo "rbench_ceres {HELPER_VERSION} ceres 2.1.0";; '
           '*) sleep 300;; esac')
LIFETIME = '''
name = "lifetime"
datasets = ["{dataset}"]
adapters = ["ceres"]
{outliers}
[[methods]]
name = "cauchy"
[[methods]]
name = "gnc-tls"
'''
"""A run of each mode: cauchy one-shot, gnc-tls --serve."""
SYNTHETIC = "synthetic:manhattan2d?n=80&seed=3"


def _marked(token: str) -> dict[int, list[str]]:
    """``pid -> argv`` of the live processes whose environment has ``MARK=token``."""
    needle = f"{MARK}={token}".encode()
    found = {}
    for pid in (d for d in os.listdir("/proc") if d.isdigit()):
        try:
            with open(f"/proc/{pid}/environ", "rb") as fh:
                if needle not in fh.read().split(b"\0"):
                    continue
            with open(f"/proc/{pid}/cmdline", "rb") as fh:
                found[int(pid)] = fh.read().decode(errors="replace").split("\0")[:-1]
        except OSError:                      # ended meanwhile, or not ours
            continue
    return found


def _left_after(token: str, wait_s: float = 15.0) -> list[str]:
    """The marked processes still alive after waiting up to ``wait_s`` for them to end."""
    end = time.monotonic() + wait_s
    while (left := _marked(token)) and time.monotonic() < end:
        time.sleep(0.1)
    return [" ".join(argv) for argv in left.values()]


@pytest.fixture
def lifetime(tmp_path, monkeypatch):
    """``(token, env, tmpdir)``: a fresh marker, an environment carrying it (TMPDIR: an empty
    folder); whatever still carries the marker at the end is killed (the old code left
    helpers sleeping)."""
    import uuid

    token = uuid.uuid4().hex
    tmpdir = tmp_path / "tmp"
    tmpdir.mkdir()
    env = dict(os.environ, **{MARK: token}, TMPDIR=str(tmpdir), PYTHONUNBUFFERED="1")
    yield token, env, tmpdir
    for pid in _marked(token):
        try:
            os.kill(pid, 9)
        except OSError:
            pass


def _scratch_left(tmpdir) -> list[str]:
    return sorted(p.name for p in tmpdir.glob("rbench-ceres-*"))


def _wait_for_helpers(token: str, proc, exe: str, n: int, wait_s: float = 300.0) -> None:
    """Wait until ``n`` marked processes run ``exe`` to solve (not ``--version``)."""
    end = time.monotonic() + wait_s
    while sum(exe in argv and "--version" not in argv for argv in _marked(token).values()) < n:
        assert proc.poll() is None, "ended before its helpers started"
        assert time.monotonic() < end, "the helpers never started"
        time.sleep(0.05)


def _sweep_cmd(tmp_path, dataset=SYNTHETIC, outliers="") -> list[str]:
    """`rbench sweep` of :data:`LIFETIME`, both runs at once."""
    cfg = tmp_path / "lifetime.toml"
    cfg.write_text(LIFETIME.format(dataset=dataset, outliers=outliers))
    return [sys.executable, "-m", "rbench.cli", "sweep", str(cfg), "--store",
            str(tmp_path / "r.sqlite"), "--jobs", "2"]


def _killed_when_solving(cmd: list[str], env: dict, token: str, exe: str, n: int,
                         solving_s: float = 0.0) -> None:
    """Start ``cmd``, SIGKILL it ``solving_s`` after ``n`` helpers started solving."""
    with subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL,
                          stderr=subprocess.DEVNULL) as p:
        _wait_for_helpers(token, p, exe, n)
        time.sleep(solving_s)
        p.kill()


def test_sweep_timeout_leaves_no_helper_behind(tmp_path, lifetime):
    """The sweep's hard limit kills runs whose helpers sleep (with a child; both modes): by
    the time the sweep has returned, nothing of them is left."""
    token, env, tmpdir = lifetime
    env[HELPER_ENV] = _fake_helper(tmp_path, SLEEPER)
    p = subprocess.run(_sweep_cmd(tmp_path) + ["--timeout", "3"], env=env,
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 3, p.stderr                  # no run succeeded
    assert "no run succeeded: 2 timeout" in p.stderr, p.stderr
    assert _left_after(token) == [] and _scratch_left(tmpdir) == []


def test_sigkill_of_a_sweep_leaves_no_helper_behind(tmp_path, lifetime):
    """SIGKILL of a sweep while its helpers sleep (both modes): nothing is left."""
    token, env, tmpdir = lifetime
    exe = env[HELPER_ENV] = _fake_helper(tmp_path, SLEEPER)
    _killed_when_solving(_sweep_cmd(tmp_path), env, token, exe, 2)
    assert _left_after(token) == [] and _scratch_left(tmpdir) == []


@pytest.mark.parametrize("method", ["cauchy", "gnc-tls"])
def test_sigkill_of_rbench_run_leaves_no_helper_behind(tmp_path, lifetime, method):
    """The same for `rbench run` (one process: no sweep to clean up after it)."""
    token, env, tmpdir = lifetime
    exe = env[HELPER_ENV] = _fake_helper(tmp_path, SLEEPER)
    cmd = [sys.executable, "-m", "rbench.cli", "run", "--dataset", SYNTHETIC, "--adapter",
           "ceres", "--method", method]
    _killed_when_solving(cmd, env, token, exe, 1)
    assert _left_after(token) == [] and _scratch_left(tmpdir) == []


@pytest.mark.slow
def test_sigkill_of_a_sweep_mid_solve_stops_the_real_helper(helper, data_dir, tmp_path,
                                                            lifetime):
    """The finding: a sweep killed while the real helper solves M3500 at 50 % outliers (for
    tens of seconds, both modes)."""
    token, env, tmpdir = lifetime
    env[HELPER_ENV] = helper
    _killed_when_solving(_sweep_cmd(tmp_path, "M3500", "seeds = 1\n[outliers]\nratio = [0.5]"),
                         env, token, helper, 2, solving_s=1.0)
    assert _left_after(token) == [] and _scratch_left(tmpdir) == []


@pytest.fixture
def marked_here(lifetime, monkeypatch):
    """:func:`lifetime` for solves in this process: its marker and TMPDIR in our environment
    (so in the helpers'), not in this process's own /proc entry."""
    token, env, tmpdir = lifetime
    monkeypatch.setenv(MARK, token)
    monkeypatch.setenv("TMPDIR", str(tmpdir))
    monkeypatch.setattr("tempfile.tempdir", None)
    return token, tmpdir


def test_adapter_timeout_kills_the_helper_and_its_child(tmp_path, marked_here, g2d):
    """The adapter's own limit (timeout_s + grace_s): the helper and what it started are gone
    when solve returns (both modes)."""
    token, tmpdir = marked_here
    exe = _fake_helper(tmp_path, SLEEPER)
    for m in ("cauchy", "gnc-tls"):
        r = CeresAdapter(helper=exe, grace_s=0.5).solve(g2d, MethodSpec.parse(m),
                                                         SolveOptions(timeout_s=0.2))
        assert r.status is Status.TIMEOUT
        assert _left_after(token) == [] and _scratch_left(tmpdir) == []


def test_what_a_helper_leaves_running_is_killed(tmp_path, marked_here, g2d):
    """A helper that exits (here: with no result) but leaves a child running: the child is
    killed with the helper's group."""
    token, tmpdir = marked_here
    exe = _fake_helper(tmp_path, 'sleep 300 >/dev/null 2>&1 & echo "not json" > "$3"')
    with pytest.raises(RbenchError, match="no readable result"):
        CeresAdapter(helper=exe).solve(g2d, MethodSpec("l2"), SolveOptions())
    assert _left_after(token) == [] and _scratch_left(tmpdir) == []


def test_solves_leave_nothing(ceres, marked_here, g2d):
    """Solves that end normally (both modes) leave no process (the keepers included) and
    nothing in TMPDIR."""
    token, tmpdir = marked_here
    g = inject(g2d, OutlierSpec(ratio=0.2, seed=1))
    for m in ("cauchy", "gnc-tls"):
        assert ceres.solve(g, MethodSpec.parse(m), SolveOptions()).status is Status.CONVERGED
    assert _marked(token) == {} and list(tmpdir.iterdir()) == []

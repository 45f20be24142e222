"""The adapter contract: what every back-end (rbench's own and third-party plugins) must do.

A test suite runs it by subclassing :class:`AdapterContract` and providing a pytest fixture
``adapter`` that returns the adapter object::

    import pytest
    from rbench.solve.contract import AdapterContract

    class TestMyAdapter(AdapterContract):
        library_versions = {"mylib": "2."}       # versions keys (and prefixes) to expect

        @pytest.fixture
        def adapter(self):
            return MyAdapter()

The class needs pytest only; it does not use rbench's own ``tests/`` folder.  The problems
are small (a 100-pose 2D grid world, a 40-pose 3D sphere; rbench's generators), so the whole
contract runs in seconds per adapter.  Every check is a test method:

``test_is_an_adapter``
    implements :class:`rbench.solve.interface.Adapter`, with a non-empty ``name``.
``test_available``
    ``available()`` returns an :class:`~rbench.solve.interface.Availability`; when ok, ``versions``
    names the library version(s) (non-empty strings, at least one with a digit, plus every
    key of :attr:`AdapterContract.library_versions` starting with its prefix).  An
    unavailable adapter fails every check (override :meth:`AdapterContract.unavailable` to
    skip instead).
``test_supports_answers_true_or_a_reason``
    ``supports()`` returns ``True`` or a non-empty string for every method of the methods
    matrix (:func:`rbench.robust.methods.method_matrix`, what ``rbench methods`` lists).
``test_clean_optimum``
    L2 on a clean graph, 2D and 3D, at a tight tolerance: status converged, poses of the
    right shape, and the NumPy engine's optimum run in the adapter's residual convention
    (:func:`rbench.solve.driver.own_residual`): cost within :attr:`cost_rtol` relative,
    poses within :attr:`pose_tol_m` / :attr:`rot_tol_deg`.
``test_robust_weights``
    every robust method of the matrix the adapter supports (30 iterations on a corrupted
    graph): status converged or max-iterations, a finite cost, weights of shape
    ``(n_edges,)``, finite, in [0, 1], 1 on the edges the method does not robustify
    (odometry).
``test_finds_gross_outliers``
    GNC-TLS and Cauchy (where supported) on an easy corrupted instance (a few uniformly
    random false loop closures): every outlier weighs less than 0.5 and less than every
    true loop closure.
``test_unsupported_is_a_config_error``
    for every method of the matrix where ``supports()`` gives a reason, ``solve()`` raises
    :class:`rbench.errors.ConfigError` (no other exception, no result).
``test_timeout``
    ``SolveOptions(timeout_s=1e-3)`` on a problem that takes tens of iterations (Huber on a
    500-pose grid world with 50 % outliers, tight tolerance; GNC-TLS on 300 poses with
    40 %) returns ``Status.TIMEOUT`` after at most half the iterations of the same solve
    without a limit (work done, not wall time: a subprocess back-end's fixed start-up cost
    or a loaded machine can dominate either wall time).  An adapter that
    cannot honour a time limit says why in :attr:`timeout_unsupported` (the check skips
    with that reason).
``test_failure``
    **the failure rule**: a back-end fault -- here absurd initial poses (translations
    ``1e200 * k``, finite, so :class:`~rbench.graph.model.PoseGraph` accepts them, but every
    residual and the cost overflow) -- must end as *either* a result with status
    ``FAILED`` or ``DIVERGED``, a non-empty ``message`` and poses of the right shape,
    *or* an exception derived from :class:`Exception` (preferably
    :class:`rbench.errors.RbenchError`).  Never a result claiming ``converged`` /
    ``max-iterations`` / ``timeout``, and never a crash: the solve runs in a forked child
    process, so a segfault in the library fails this check instead of killing the test
    run.
``test_deterministic``
    the same solve twice (GNC-TLS, else Cauchy, else L2, on the corrupted instance) gives
    bit-identical poses and weights.
``test_max_iterations_one``
    ``max_iterations=1`` (L2, clean 2D graph, which needs more): status ``max-iterations``
    (or ``converged``) with ``iterations <= 1``; ``iterations`` counts steps of the
    minimizer, not the evaluation of the starting point.
"""
from __future__ import annotations

import dataclasses
import faulthandler
import functools
import math
import multiprocessing
import re
import traceback

import numpy as np
import pytest

from rbench.graph import generators
from rbench.solve.interface import (Adapter, Availability, SolveOptions, SolveResult, Status, get_adapter)
from rbench.graph.crosscheck import pose_difference
from rbench.solve.driver import own_residual
from rbench.errors import ConfigError
from rbench.robust.methods import GNC_VARIANTS, MethodSpec, method_matrix
from rbench.graph.model import PoseGraph
from rbench.graph.outliers import OutlierSpec, inject

__all__ = ["AdapterContract", "clean_graph", "corrupted_graph", "numpy_reference"]

#: tight stopping for the optimum comparisons (g2o's LM at 1e-10 stops short, crosscheck)
TIGHT = SolveOptions(rel_cost_tol=1e-12, max_iterations=500)


# ------------------------------------------------------------------------------ problems
@functools.cache
def clean_graph(dim: int) -> PoseGraph:
    """The clean problems: 100-pose 2D grid world (145 edges), 40-pose 3D sphere (71)."""
    if dim == 2:
        return generators.manhattan_2d(n_poses=100, seed=1)
    return generators.sphere_3d(n_rings=5, poses_per_ring=8, seed=1)


@functools.cache
def corrupted_graph(dim: int = 2) -> PoseGraph:
    """:func:`clean_graph` with 4 uniformly random (gross) false loop closures."""
    return inject(clean_graph(dim), OutlierSpec(count=4, seed=1))


@functools.cache
def timeout_graph(strategy: str = "irls") -> PoseGraph:
    """Problems that need tens of iterations (measured 20-130): for IRLS a 500-pose grid
    world with 50 % outliers, for GNC (slower per iteration in GTSAM) 300 poses, 40 %."""
    n, ratio = (500, 0.5) if strategy == "irls" else (300, 0.4)
    return inject(generators.manhattan_2d(n_poses=n, seed=2), OutlierSpec(ratio=ratio, seed=1))


@functools.cache
def absurd_graph() -> PoseGraph:
    """:func:`clean_graph` (2D) started at translations ``1e200 * k``: finite poses whose
    residuals overflow."""
    g = clean_graph(2)
    far = np.zeros_like(g.poses)
    far[:, 0] = 1e200 * np.arange(g.n_poses)
    return g.replace(poses=g.poses + far)


@functools.cache
def numpy_reference(dim: int, residual: str) -> SolveResult:
    """The NumPy engine's clean L2 optimum of :func:`clean_graph` in ``residual`` (the
    ``numpy`` adapter, found as every adapter is: :func:`rbench.solve.interface.get_adapter`)."""
    return get_adapter("numpy").solve(clean_graph(dim), MethodSpec("l2"),
                                      dataclasses.replace(TIGHT, residual=residual))


def _outcome(adapter, graph: PoseGraph, method: MethodSpec, options: SolveOptions):
    """``adapter.solve`` as plain data: ``("result", status, message, poses shape, all
    finite)`` or ``("raised", the exception type's MRO names, text)``."""
    try:
        r = adapter.solve(graph, method, options)
    except BaseException as exc:  # noqa: BLE001 - reported, judged by the caller
        return ("raised", [c.__name__ for c in type(exc).__mro__],
                "".join(traceback.format_exception_only(type(exc), exc)).strip())
    return ("result", getattr(r.status, "value", r.status), r.message, np.shape(r.poses),
            bool(np.all(np.isfinite(r.poses))))


def _solve_in_child(adapter, graph: PoseGraph, method: MethodSpec, options: SolveOptions,
                    timeout_s: float = 120.0):
    """:func:`_outcome` in a forked child, or ``("crashed", how)`` when the child dies or
    does not answer.  Without ``fork`` (Windows) it runs in this process."""
    if "fork" not in multiprocessing.get_all_start_methods():
        return _outcome(adapter, graph, method, options)
    ctx = multiprocessing.get_context("fork")
    recv, send = ctx.Pipe(duplex=False)

    def child():
        faulthandler.disable()          # a crash is reported by the parent, not dumped
        send.send(_outcome(adapter, graph, method, options))
        send.close()

    p = ctx.Process(target=child, daemon=True)
    p.start()
    send.close()
    try:
        if not recv.poll(timeout_s):
            p.kill()
            p.join()
            return ("crashed", f"no answer within {timeout_s} s")
        out = recv.recv()
    except EOFError:
        p.join()
        return ("crashed", f"exit code {p.exitcode}")
    p.join()
    return out


#: the GNC variants the contract runs: one per schedule (each is a different outer-loop
#: path); the others differ only in the kernel or the first control parameter
CONTRACT_GNC_VARIANTS = ("gnc-tls-restart", "gnc-tls-warm", "gnc-tls-fast-gate")


def _robust_methods() -> dict[str, MethodSpec]:
    return {n: m for n, m in method_matrix().items()
            if not (m.kernel == "l2" and m.strategy == "irls")
            and (n not in GNC_VARIANTS or n in CONTRACT_GNC_VARIANTS)}


# ------------------------------------------------------------------------------ contract
class AdapterContract:
    """Base class of an adapter's contract tests (module docstring).  Subclasses provide
    the ``adapter`` fixture and may tune the class attributes below."""

    #: ``versions`` keys the adapter must report, each with the prefix its value starts with
    library_versions: dict[str, str] = {}
    #: clean optimum against NumPy: relative cost, translation (m), rotation (deg)
    cost_rtol: float = 1e-9
    pose_tol_m: float = 2e-5
    rot_tol_deg: float = 1e-3
    #: the reason when the adapter cannot honour a time limit
    timeout_unsupported: str | None = None

    @pytest.fixture
    def adapter(self):
        pytest.fail(f"{type(self).__name__} must define a fixture `adapter` returning the "
                    "adapter object")

    def unavailable(self, reason: str):
        """Called when ``available()`` is not ok: fails (override to skip)."""
        pytest.fail(f"adapter unavailable: {reason}")

    @pytest.fixture
    def ready(self, adapter):
        """The adapter, checked to be available."""
        av = adapter.available()
        if not av.ok:
            self.unavailable(av.reason)
        return adapter

    # ---------------------------------------------------------------- helpers
    @staticmethod
    def check_result(graph: PoseGraph, r: SolveResult):
        assert isinstance(r, SolveResult), type(r)
        assert isinstance(r.status, Status), r.status
        assert r.poses.shape == graph.poses.shape, r.poses.shape
        assert isinstance(r.iterations, (int, np.integer)) and r.iterations >= 0
        assert r.solver_time_s >= 0

    # ---------------------------------------------------------------- checks
    def test_is_an_adapter(self, adapter):
        assert isinstance(adapter, Adapter)
        assert isinstance(adapter.name, str) and adapter.name

    def test_available(self, adapter):
        av = adapter.available()
        assert isinstance(av, Availability), type(av)
        if not av.ok:
            assert isinstance(av.reason, str) and av.reason, "unavailable without a reason"
            self.unavailable(av.reason)
        assert av.versions, "available() names no library version"
        assert all(isinstance(k, str) and isinstance(v, str) and v
                   for k, v in av.versions.items()), av.versions
        assert any(re.search(r"\d", v) for v in av.versions.values()), av.versions
        for key, prefix in self.library_versions.items():
            assert av.versions.get(key, "").startswith(prefix), (key, prefix, av.versions)

    def test_supports_answers_true_or_a_reason(self, ready):
        for n, m in method_matrix().items():
            ok = ready.supports(m)
            assert ok is True or (isinstance(ok, str) and ok), (n, ok)

    @pytest.mark.parametrize("dim", [2, 3])
    def test_clean_optimum(self, ready, dim):
        g = clean_graph(dim)
        residual = own_residual(ready)
        ref = numpy_reference(dim, residual)
        r = ready.solve(g, MethodSpec("l2"), dataclasses.replace(TIGHT, residual=residual))
        self.check_result(g, r)
        assert r.status is Status.CONVERGED, r.message
        assert abs(r.cost - ref.cost) <= self.cost_rtol * ref.cost, (r.cost, ref.cost)
        dt, dr = pose_difference(dim, r.poses, ref.poses)
        assert dt <= self.pose_tol_m and dr <= self.rot_tol_deg, (dt, dr)
        # plain least squares weighs every edge 1, and says so (its detection is defined)
        assert r.weights is not None and np.shape(r.weights) == (g.n_edges,), "no weights"
        np.testing.assert_array_equal(r.weights, 1.0)

    def test_robust_weights(self, ready):
        g = corrupted_graph()
        for n, m in _robust_methods().items():
            if ready.supports(m) is not True:
                continue
            r = ready.solve(g, m, SolveOptions(max_iterations=30))
            self.check_result(g, r)
            assert r.status in (Status.CONVERGED, Status.MAX_ITERATIONS), (n, r.message)
            assert math.isfinite(r.cost), (n, r.cost)
            w = r.weights
            assert w is not None and np.shape(w) == (g.n_edges,), (n, np.shape(w))
            assert np.all(np.isfinite(w)) and np.all((w >= 0) & (w <= 1)), (n, w.min(), w.max())
            np.testing.assert_array_equal(w[~m.robust_mask(g)], 1.0, err_msg=n)

    @pytest.mark.parametrize("name", ["gnc-tls", "cauchy"])
    def test_finds_gross_outliers(self, ready, name):
        g, m = corrupted_graph(), MethodSpec.parse(name)
        if ready.supports(m) is not True:
            pytest.skip(f"{ready.name} does not run {name}")
        r = ready.solve(g, m, SolveOptions())
        assert r.status is Status.CONVERGED, r.message
        out, inl = r.weights[g.is_outlier], r.weights[g.loop_mask & ~g.is_outlier]
        assert out.max() < 0.5 and out.max() < inl.min(), (out, inl.min())

    def test_unsupported_is_a_config_error(self, ready):
        g = clean_graph(2)
        for n, m in method_matrix().items():
            why = ready.supports(m)
            if why is True:
                continue
            try:
                r = ready.solve(g, m, SolveOptions())
            except ConfigError:
                continue
            except Exception as exc:
                pytest.fail(f"{n}: supports() says {why!r} but solve() raised "
                            f"{type(exc).__name__}: {exc}")
            pytest.fail(f"{n}: supports() says {why!r} but solve() returned {r.status}")

    @pytest.mark.parametrize("name", ["huber", "gnc-tls"])
    def test_timeout(self, ready, name):
        if self.timeout_unsupported:
            pytest.skip(self.timeout_unsupported)
        m = MethodSpec.parse(name)
        if ready.supports(m) is not True:
            pytest.skip(f"{ready.name} does not run {name}")
        g = timeout_graph(m.strategy)
        full = ready.solve(g, m, TIGHT)
        assert full.status is not Status.TIMEOUT, full.message
        r = ready.solve(g, m, dataclasses.replace(TIGHT, timeout_s=1e-3))
        self.check_result(g, r)
        assert r.status is Status.TIMEOUT, (r.status, r.message)
        # Stopped early, judged by work done rather than wall time: a subprocess back-end's
        # fixed start-up cost (and a loaded machine) can dominate either wall time.
        assert r.iterations <= full.iterations // 2, (r.iterations, full.iterations)

    def test_failure(self, ready):
        g = absurd_graph()
        out = _solve_in_child(ready, g, MethodSpec("l2"), SolveOptions())
        if out[0] == "crashed":
            pytest.fail(f"the solve crashed the process: {out[1]}")
        if out[0] == "raised":
            assert "Exception" in out[1], f"raised a non-Exception: {out[2]}"
            return
        _, status, message, shape, _finite = out
        assert status in (Status.FAILED.value, Status.DIVERGED.value), (status, message)
        assert message, f"status {status} without a message"
        assert shape == g.poses.shape, shape

    def test_deterministic(self, ready):
        g = corrupted_graph()
        for name in ("gnc-tls", "cauchy", "l2"):
            m = MethodSpec.parse(name)
            if ready.supports(m) is True:
                break
        a, b = (ready.solve(g, m, SolveOptions()) for _ in range(2))
        assert a.poses.tobytes() == b.poses.tobytes(), name
        assert (a.weights is None) == (b.weights is None), name
        if a.weights is not None:
            assert np.asarray(a.weights).tobytes() == np.asarray(b.weights).tobytes(), name
        assert a.status == b.status and a.iterations == b.iterations, name
        assert a.cost == b.cost or (math.isnan(a.cost) and math.isnan(b.cost)), name

    def test_max_iterations_one(self, ready):
        g = clean_graph(2)
        r = ready.solve(g, MethodSpec("l2"), SolveOptions(max_iterations=1))
        self.check_result(g, r)
        assert r.status in (Status.MAX_ITERATIONS, Status.CONVERGED), (r.status, r.message)
        assert r.iterations <= 1, r.iterations

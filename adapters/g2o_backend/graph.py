"""An rbench :class:`~rbench.graph.model.PoseGraph` as a g2o ``SparseOptimizer``, and running it.

This is the only module that imports ``g2opy`` (the package :mod:`adapters.g2o_backend`
imports it lazily, so loading the adapter's entry point does not).

Problem
-------
* Vertex ``k`` is pose ``k`` (id ``k``): ``VertexSE2`` with ``[x, y, theta]`` or
  ``VertexSE3`` with ``[x, y, z, qx, qy, qz, qw]`` (unit quaternion), exactly rbench's
  vector form (g2o's ``set_estimate_data`` takes the same layout).
* Edge ``e`` is ``EdgeSE2`` / ``EdgeSE3`` from ``edge_i[e]`` to ``edge_j[e]`` with
  measurement ``Z_e`` and the *full* information ``from_tangent(info, dim, "g2o")``:
  rbench's information is on ``r = Log(Z^-1 Xi^-1 Xj)``, g2o's residual is the plain
  ``(x, y, theta)`` of ``Z^-1 Xi^-1 Xj`` in 2D (same information) and translation + the
  quaternion vector part (``~ omega / 2``) in 3D (rotation block x4, cross block x2).  The
  two residuals agree to first order, so clean optima differ only by the higher-order
  terms: max 4.9e-6 m / 1.1e-6 rad on manhattan2d-1k, 9.0e-5 m / 7.1e-6 rad on
  sphere3d-2500 (``tests/test_g2o_backend.py``).  Large residuals (outliers) differ at first
  order, so robust optima with outliers are different points (Huber at 10 %: 12.9 m).
  Far from the optimum g2o's quaternion residual also linearizes worse: GN from
  sphere2500's initial values takes 17 iterations (NumPy's Log residual: 6).
* Gauge: the vertices in ``graph.fixed``, else vertex 0, are ``set_fixed`` (as the NumPy
  engine; GTSAM's choice is the same for graphs without priors, and the g2o adapter refuses
  prior edges).

Linear solver
-------------
g2opy 2.3.0 exposes Eigen (``SimplicialLLT`` with AMD on the block structure), PCG and
dense solvers (no CHOLMOD, no CSparse).  Measured on this machine (2 cores), LM from the
file's initial values, relative chi2 tolerance 1e-6:

============== ================================ ================================
dataset        ``LinearSolverEigen*``           ``LinearSolverPCG*``
============== ================================ ================================
M3500          27 it, 0.33 s, chi2 137.9129511  33 it, 13.9 s, chi2 137.9129767
sphere2500     18 it, 6.4 s,  chi2 14641.49283  16 it, 2.4 s,  chi2 14644.97364
sphere3d-2500  21 it, 8.0 s,  chi2 14690.0906   24 it, 7.0 s,  chi2 14690.14463
manhattan2d-1k 12 it, 0.04 s, chi2 1430.195532  16 it, 0.49 s, chi2 1430.202662
============== ================================ ================================

One iteration: M3500 7.6 ms (Eigen) vs 18.5 ms (PCG); sphere2500 230-350 ms (Eigen, the
Cholesky factor has 1.9e6 non-zeros) vs 33 ms (PCG).  PCG is inexact: it stops 2e-7 ..
2e-4 above the optimum, and its GN runs end 1e-3 above it.  The exact solver is used:
``BlockSolverSE2/SE3`` (fixed-size blocks; ``BlockSolverX`` measured equal) over
``LinearSolverEigenSE2/SE3`` with block ordering (g2o's default; without it 2-5 % slower).
Dense is O(n^3): 1.8 s per iteration already on manhattan2d-1k (Eigen 1.6 ms, PCG 6-11
ms), so it was not run on M3500 / sphere2500.
"""
from __future__ import annotations

import dataclasses
import time

import g2opy as g2o
import numpy as np

from rbench.numerics import lie
from rbench.solve.interface import IterationRecord, Status, solver_account
from rbench.errors import ConfigError
from rbench.graph.io.parametrization import from_tangent
from rbench.graph.model import EdgeKind, PoseGraph

LINEAR_SOLVER = "Eigen SimplicialLLT, AMD block ordering"
#: ``SparseOptimizerTerminateAction.set_max_iterations``: never the reason to stop.
_NO_CAP = 2 ** 30


@dataclasses.dataclass
class G2oGraph:
    """A built optimizer and the Python handles that keep its parts alive."""

    dim: int
    optimizer: object
    vertices: list
    edges: list
    information: np.ndarray          # (m, d, d) in g2o's residual convention
    keep: list                       # algorithm, block and linear solver, kernels, actions
    active: np.ndarray               # (m,) bool: edges at optimization level 0
    weights: np.ndarray              # (m,) GNC weights in the information (1 = none)
    solver_time_s: float = 0.0       # accumulated wall time of optimize()
    stop: object = None              # the SparseOptimizerTerminateAction (see optimize)


def _algorithm(dim: int, algorithm: str):
    d = "SE2" if dim == 2 else "SE3"
    linear = getattr(g2o, f"LinearSolverEigen{d}")()
    block = getattr(g2o, f"BlockSolver{d}")(linear)
    Algo = g2o.OptimizationAlgorithmLevenberg if algorithm == "lm" else \
        g2o.OptimizationAlgorithmGaussNewton
    return Algo(block), [linear, block]


def _unit_quaternions(dim: int, P: np.ndarray) -> np.ndarray:
    P = np.array(P, dtype=float)
    if dim == 3:
        P[:, 3:] = lie.quat_normalize(P[:, 3:])
    return P


def build(graph: PoseGraph, poses: np.ndarray, algorithm: str = "lm") -> G2oGraph:
    """The g2o problem of ``graph`` starting at ``poses`` (module docstring)."""
    if np.any(graph.kind == EdgeKind.PRIOR):
        raise ConfigError("the g2o adapter does not support prior edges (i == j); "
                          f"{graph.name or 'this graph'} has "
                          f"{int(np.count_nonzero(graph.kind == EdgeKind.PRIOR))}")
    opt = g2o.SparseOptimizer()
    algo, parts = _algorithm(graph.dim, algorithm)
    opt.set_algorithm(algo)
    Vertex, Edge = (g2o.VertexSE2, g2o.EdgeSE2) if graph.dim == 2 else \
        (g2o.VertexSE3, g2o.EdgeSE3)
    info = from_tangent(graph.information, graph.dim, "g2o")
    P = _unit_quaternions(graph.dim, poses)
    Z = _unit_quaternions(graph.dim, graph.measurements)
    fixed = set((graph.fixed if graph.fixed.size else np.array([0])).tolist())
    # g2o's API is one object per vertex and edge; this module holds every loop over them.
    vertices = []
    for k in range(graph.n_poses):
        v = Vertex()
        v.set_id(k)
        v.set_estimate_data(P[k])
        v.set_fixed(k in fixed)
        opt.add_vertex(v)
        vertices.append(v)
    edges = []
    for e, (i, j) in enumerate(zip(graph.edge_i.tolist(), graph.edge_j.tolist())):
        ed = Edge()
        ed.set_vertex(0, vertices[i])
        ed.set_vertex(1, vertices[j])
        ed.set_measurement_data(Z[e])
        ed.set_information(info[e])
        opt.add_edge(ed)
        edges.append(ed)
    return G2oGraph(graph.dim, opt, vertices, edges, info, [algo, *parts],
                    np.ones(graph.n_edges, bool), np.ones(graph.n_edges))


# ----------------------------------------------------------------------------- state
def set_poses(gg: G2oGraph, poses: np.ndarray) -> None:
    P = _unit_quaternions(gg.dim, poses)
    for v, p in zip(gg.vertices, P):
        v.set_estimate_data(p)


def get_poses(gg: G2oGraph) -> np.ndarray:
    """Current estimates in rbench's vector form (3D: ``qw >= 0``)."""
    P = np.array([v.get_estimate_data() for v in gg.vertices], dtype=float)
    return _unit_quaternions(gg.dim, P)


def x2(graph: PoseGraph, information: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """g2o's ``chi2`` of every edge without robust kernel, ``e^T Omega e``, vectorised.

    ``e`` is g2o's residual of ``Z^-1 Xi^-1 Xj``: ``(x, y, theta)`` in 2D (theta wrapped),
    translation and quaternion vector part (``qw >= 0``) in 3D -- the first ``d`` entries
    of rbench's ``between(Z, between(Xi, Xj))``.  Equal to ``EdgeSE*.chi2()`` (checked in
    the tests) and usable for edges that are inactive or carry a GNC weight."""
    rel = lie.between(graph.dim, poses[graph.edge_i], poses[graph.edge_j])
    err = lie.between(graph.dim, graph.measurements, rel)[:, :graph.tangent_dim]
    return np.einsum("ei,eij,ej->e", err, information, err)


def edge_chi2(gg: G2oGraph) -> np.ndarray:
    """``chi2()`` of every edge as g2o computes it (slow: two calls per edge; tests)."""
    out = np.empty(len(gg.edges))
    for k, ed in enumerate(gg.edges):
        ed.compute_error()
        out[k] = ed.chi2()
    return out


# ----------------------------------------------------------------------------- weighting
def set_kernel(gg: G2oGraph, mask: np.ndarray, name: str, args) -> None:
    """``g2o.<name>(*args)`` (one shared instance: g2o kernels are stateless) on the masked
    edges; ``name == ""`` means no kernel."""
    if not name:
        return
    kernel = getattr(g2o, name)(*[float(a) for a in args])
    gg.keep.append(kernel)
    for k in np.flatnonzero(mask).tolist():
        gg.edges[k].set_robust_kernel(kernel)


def set_weights(gg: G2oGraph, w: np.ndarray, prune: bool = True) -> None:
    """GNC weights: information ``w_e Omega_e`` on every edge whose weight changed; with
    ``prune``, edges with ``w == 0`` leave the optimization (level 1) instead of entering
    the normal equations with a zero block.  Same iterates (costs equal to all printed
    digits), much less Cholesky fill from the rejected loop closures: GNC-TLS at 50 %
    outliers 1.2 s vs 5.6 s (manhattan2d-1k), 2.1 s vs 16.4 s (sphere3d 20x20), 71 s vs
    418 s (M3500)."""
    w = np.asarray(w, float)
    for k in np.flatnonzero(w != gg.weights).tolist():
        gg.edges[k].set_information(gg.information[k] * w[k])
    gg.weights = w.copy()
    active = (w > 0) if prune else np.ones(w.shape, bool)
    for k in np.flatnonzero(active != gg.active).tolist():
        gg.edges[k].set_level(0 if active[k] else 1)
    gg.active = active


# ----------------------------------------------------------------------------- solving
@dataclasses.dataclass
class Run:
    """One :func:`optimize` call."""

    status: Status
    iterations: int
    message: str
    log: list
    initial_chi2: float              # robust chi2 (g2o scale) at the start
    final_chi2: float                # robust chi2 at the end


def _chi2(opt) -> float:
    opt.compute_active_errors()
    return float(opt.active_robust_chi2())


def _terminate_actions(gg: G2oGraph):
    """g2o's stop test, a ``SparseOptimizerTerminateAction`` after each iteration: stop
    when ``0 <= (chi2_before - chi2_after) / chi2_after < tol`` (checked from the second
    iteration of an ``optimize()`` call on).  Once it fires, the optimizer's stop flag
    stays set; a second action, registered *before* each iteration with tolerance 0 (never
    fires), clears it when ``initialize_optimization`` announces iteration -1."""
    if gg.stop is None:
        stop, reset = g2o.SparseOptimizerTerminateAction(), g2o.SparseOptimizerTerminateAction()
        reset.set_gain_threshold(0.0)
        for a in (stop, reset):
            a.set_max_iterations(_NO_CAP)
        gg.optimizer.add_post_iteration_action(stop)
        gg.optimizer.add_pre_iteration_action(reset)
        gg.optimizer.set_compute_batch_statistics(True)
        gg.keep += [stop, reset]     # the optimizer's stop flag points into one of them
        gg.stop = stop
    return gg.stop


#: g2o's algorithm classes -> ``SolveOptions.algorithm``
ALGORITHMS = {"OptimizationAlgorithmLevenberg": "lm", "OptimizationAlgorithmGaussNewton": "gn"}


def set_tolerance(gg: G2oGraph, rel_cost_tol: float) -> None:
    """g2o's stop test (:func:`_terminate_actions`) at gain threshold ``rel_cost_tol``."""
    _terminate_actions(gg).set_gain_threshold(float(rel_cost_tol))


def account(gg: G2oGraph, max_iterations: int) -> dict:
    """What g2o was given, read back from the optimizer: its algorithm's class, the stop
    test's gain threshold; ``max_iterations`` the count a full ``optimize()`` is passed
    (:func:`rbench.solve.interface.solver_account`).  No step test; g2o's residual."""
    name = type(gg.optimizer.algorithm()).__name__
    return solver_account(algorithm=ALGORITHMS.get(name, name), max_iterations=max_iterations,
                          rel_cost_tol=_terminate_actions(gg).gain_threshold(), step_tol=None,
                          residual="g2o", linear_solver=LINEAR_SOLVER)


def optimize(gg: G2oGraph, max_iterations: int, rel_cost_tol: float,
             deadline: float | None = None, t0: float | None = None,
             weights: np.ndarray | None = None, on_step=None) -> Run:
    """Run g2o's LM/GN from the current estimates, on the edges at level 0.

    Convergence: an iteration that lowers the robust chi2 by less than ``rel_cost_tol``
    relative to the new value (the NumPy engine's test, applied by g2o's
    ``SparseOptimizerTerminateAction``), or LM finding no damping that lowers it.
    Timeout: g2o has no wall-clock limit and its Python bindings take no callback
    (``HyperGraphAction`` cannot be subclassed; ``set_force_stop_flag`` binds a ``bool*``
    to a temporary), so with a ``deadline`` ``optimize()`` runs in chunks sized from the
    measured time per iteration (half the remaining time per chunk, at least one
    iteration).  g2o's LM re-initialises its damping at the start of every ``optimize()``
    call, so a timed run can differ slightly from an untimed one, which makes one call
    (M3500, LM, timeout never reached: 24 vs 27 iterations, costs equal to 1e-9).

    ``weights`` (GNC) only fill the log's weight columns.  The log has one record per
    iteration, from g2o's batch statistics: cost ½·chi2 (robust), step norm and damping
    NaN (g2o does not expose them), ``time_s`` since ``t0`` (g2o's own iteration times).
    ``on_step`` (:data:`~rbench.solve.interface.OnStep`) is told those records after each
    ``optimize()`` call: per chunk with a ``deadline``, at the end without one (g2opy takes
    no per-iteration callback, and chunking an untimed run would change its iterates).
    """
    opt = gg.optimizer
    t0 = time.perf_counter() if t0 is None else t0
    set_tolerance(gg, rel_cost_tol)
    stop = gg.stop
    if not opt.initialize_optimization(0):
        return Run(Status.FAILED, 0, "g2o initialize_optimization() failed", [], np.nan, np.nan)
    chi0 = _chi2(opt)
    w = np.ones(len(gg.edges)) if weights is None else np.asarray(weights, float)
    n_active = int(np.count_nonzero(gg.active & (w > 0)))
    wmin, wmean = float(w.min(initial=1.0)), (float(w.mean()) if w.size else 1.0)
    log: list[IterationRecord] = []
    done, n, short, spent = 0, 0, False, 0.0
    while done < max_iterations:
        todo = max_iterations - done
        if deadline is not None:
            left = deadline - time.perf_counter()
            todo = 1 if not done else max(1, min(todo, int(0.5 * left * done / spent)))
        ts = time.perf_counter()
        n = opt.optimize(todo)
        spent += time.perf_counter() - ts
        stats = [s for s in opt.batch_statistics()[:todo] if s.iteration >= 0]
        elapsed = ts - t0
        for k, s in enumerate(stats):
            elapsed += float(s.time_iteration)
            log.append(IterationRecord(done + k + 1, 0.5 * float(s.chi2), np.nan, np.nan,
                                       n_active, wmin, wmean, elapsed))
            if on_step is not None:
                on_step(done + k + 1, 0.5 * float(s.chi2), np.nan)
        done += len(stats)
        short = len(stats) < todo
        if n <= 0 or short or opt.force_stop_flag() or \
                (deadline is not None and time.perf_counter() > deadline):
            break
    gg.solver_time_s += spent
    chi = _chi2(opt)
    if n < 0:
        status, msg = Status.CONVERGED, "nothing to optimize (every vertex is fixed)"
    elif n == 0 and max_iterations > 0:   # g2o returns 0 when the algorithm failed
        status, msg = Status.FAILED, "g2o optimize() failed (linear solve or structure)"
    elif not np.isfinite(chi):
        status, msg = Status.DIVERGED, "chi2 is not finite"
    elif opt.force_stop_flag():
        status, msg = Status.CONVERGED, "relative chi2 decrease below tolerance"
    elif short:
        status, msg = Status.CONVERGED, "LM found no step that decreases chi2"
    elif done < max_iterations:
        status, msg = Status.TIMEOUT, "time limit reached"
    else:
        status, msg = Status.MAX_ITERATIONS, f"reached {max_iterations} iterations"
    return Run(status, done, msg, log, chi0, chi)

"""The initial guess a run starts from, as an explicit, recorded choice (``--init``).

A robust back-end cannot be judged without saying where it started: from an
odometry-chained guess many *true* loop closures already sit far outside any χ² gate, while
a file that ships near-optimal vertices makes every method look good.  Every adapter of a
run starts from the same poses, computed here once, before the adapter sees the graph.

Strategies (``InitSpec.strategy``):

``file``
    the dataset's own vertices (what the file, generator or injector wrote).
``odometry``
    dead reckoning along the odometry edges from the first pose (its pose in the file).
``spanning-tree``
    composition along a breadth-first spanning tree from the first pose: over all edges
    (``edges=all``, loop closures included, so an outlier in the tree bends it) or over
    odometry only (``edges=odometry``).
``chordal``
    rotations by the chordal relaxation -- linear least squares on the rotation-matrix
    entries, ``R_j - R_i Z_ij = 0`` weighted by ``tr(Omega_rr) / (2 d_r)`` per edge, the
    anchor's rotation held -- each block then projected onto SO(d) by SVD; translations by
    linear least squares with those rotations fixed, ``t_j - t_i = R_i t_ij`` weighted by
    the translation information block in the residual's frame (Carlone, Tron, Daniilidis,
    Dellaert, "Initialization techniques for 3D SLAM: a survey on rotation estimation and
    its use in pose graph optimization", ICRA 2015).  Sparse, 2D and 3D, priors included;
    the anchor is the NumPy engine's gauge (``graph.fixed``, else pose 0, at its pose in
    the file).  :mod:`rbench.init.chordal` has the details and how it relates to GTSAM's
    ``InitializePose3``.
``robust-chordal``
    graduated non-convexity with truncated least squares (Yang, Antonante, Tzoumas,
    Carlone, "Graduated Non-Convexity for Robust Spatial Perception", RA-L 2020) with the
    chordal initialization as its inner solver: every outer iteration re-weighs the loop
    closures by their full ``x^2`` at the current chordal poses against
    ``chi2.ppf(prob, d)`` and solves both linear stages again; odometry and priors are
    known inliers.  Keys ``prob`` (default 0.9999, looser than the solvers' 0.99: chordal
    is not the ML estimate and its true loop closures' residuals run higher; too loose a
    gate admits outliers that happen to fit -- BENCHMARKS.md "Initial guess" has the
    measurements), ``step`` (GNC's factor on mu, default 1.4) and ``floor`` (a loop
    closure weighted below it is left out of the linear solves, default 1e-3;
    :class:`rbench.init.chordal.RobustParams` says why) and ``cg`` (conjugate-gradient
    iterations tried on the first, all-edges solve before it is factored, default 80;
    ``cg=0``: factored).  Needs the odometry edges and priors alone to connect the graph
    (it may reject every loop closure).  Why not GNC on the rotations alone, or PCM:
    :mod:`rbench.init.chordal` and BENCHMARKS.md "Initial guess".
``ground-truth``
    the dataset's ground truth.
``ground-truth+noise``
    the ground truth perturbed on the right by seeded Gaussian tangent noise
    (``rot_deg``, ``trans_m`` standard deviations), for controlled studies.

Plugins add strategies that need their library (:func:`rbench.plugins.initial_guesses`;
rbench's GTSAM adapter offers ``lago``, GTSAM's 2D LAGO: :mod:`adapters.gtsam_backend.lago`);
they are graph-based, taking ``outliers`` as the strategies above do.

Whether the labelled outlier loop closures take part is explicit (``outliers=include``, the
default and what a real system does; ``outliers=exclude`` drops the injected ones, an oracle
for controlled studies, and needs labels).

Text form (CLI, sweep configs, records): ``STRATEGY[?key=value&...]``, e.g. ``odometry``,
``spanning-tree?edges=odometry``, ``chordal?outliers=exclude``, ``robust-chordal?prob=0.99``,
``ground-truth+noise?rot_deg=2&trans_m=0.1&seed=3``.  :attr:`InitSpec.label` writes the
canonical form (defaults omitted) and :meth:`InitSpec.parse` reads it back.
"""
from __future__ import annotations

import dataclasses
import time
from typing import Any

import numpy as np

from rbench.init import chordal
from rbench.numerics import chi2, lie
from rbench import plugins
from rbench.errors import ConfigError, RbenchError
from rbench.graph.spanning_tree import DisconnectedGraph, chain_poses
from rbench.graph.model import EdgeKind, PoseGraph

#: rbench's own strategies; plugins add theirs (:func:`strategies`)
STRATEGIES = ("file", "odometry", "spanning-tree", "chordal", "robust-chordal",
              "ground-truth", "ground-truth+noise")
#: the keys each strategy takes, beyond ``outliers`` (which all graph-based ones take)
_KEYS = {"spanning-tree": ("edges",), "robust-chordal": ("prob", "step", "floor", "cg"),
         "ground-truth+noise": ("rot_deg", "trans_m", "seed")}
_FLOAT_KEYS = ("rot_deg", "trans_m", "prob", "step", "floor")
#: the strategies that use no edges (every other one is graph-based: plugins' too)
_WITHOUT_EDGES = ("file", "ground-truth", "ground-truth+noise")


def strategies(offered: dict | None = None) -> tuple[str, ...]:
    """Every strategy there is: rbench's own, then those the plugins offer (``offered``,
    default :func:`rbench.plugins.initial_guesses`)."""
    offered = plugins.initial_guesses() if offered is None else offered
    return STRATEGIES + tuple(s for s in offered if s not in STRATEGIES)


def _plugin(strategy: str) -> plugins.Plugin:
    """The plugin that computes ``strategy``.  ConfigError when none does, naming the
    strategies there are and the plugins that failed to load."""
    loaded = plugins.load()
    offered = plugins.initial_guesses(loaded)
    if strategy in offered:
        return offered[strategy]
    broken = [f"{p.name} ({p.error})" for p in loaded.values() if p.obj is None]
    idle = [f"{p.name} ({why})" for p in loaded.values()
            if p.obj is not None and (why := plugins.unavailable(p)) is not None]
    raise ConfigError(f"unknown initial guess {strategy!r}; choose from "
                      + ", ".join(strategies(offered))
                      + (f"; plugins that failed to load: {'; '.join(broken)}" if broken else "")
                      + (f"; plugins unavailable here: {'; '.join(idle)}" if idle else ""))


@dataclasses.dataclass(frozen=True)
class InitSpec:
    """One initial-guess strategy and its parameters (module docstring)."""

    strategy: str = "file"
    outliers: str = "include"   # include | exclude (the labelled injected outliers)
    edges: str = "all"          # spanning-tree only: all | odometry
    rot_deg: float = 0.0        # ground-truth+noise: rotation noise std, degrees
    trans_m: float = 0.0        # ground-truth+noise: translation noise std, metres
    seed: int = 0               # ground-truth+noise
    prob: float = 0.9999        # robust-chordal: chi-square probability of the TLS gate
    step: float = 1.4           # robust-chordal: GNC's factor on mu per outer iteration
    floor: float = chordal.WEIGHT_FLOOR   # robust-chordal: weights below it left out of the solves
    cg: int = chordal.PCG_MAXITER         # robust-chordal: CG iterations of the all-edges solve

    def __post_init__(self):
        if self.strategy not in STRATEGIES:
            _plugin(self.strategy)                      # ConfigError unless a plugin offers it
        if self.outliers not in ("include", "exclude"):
            raise ConfigError(f"init outliers={self.outliers!r}: use include or exclude")
        if self.edges not in ("all", "odometry"):
            raise ConfigError(f"init edges={self.edges!r}: use all or odometry")
        if self.rot_deg < 0 or self.trans_m < 0:
            raise ConfigError("init noise standard deviations must be >= 0")
        if not 0.0 < self.prob < 1.0:
            raise ConfigError(f"init prob={self.prob:g}: a probability in (0, 1)")
        if not self.step > 1.0:
            raise ConfigError(f"init step={self.step:g}: GNC's step must be > 1")
        if not 0.0 <= self.floor < 1.0:
            raise ConfigError(f"init floor={self.floor:g}: a weight in [0, 1)")
        if self.cg < 0:
            raise ConfigError(f"init cg={self.cg}: an iteration count >= 0")

    @classmethod
    def parse(cls, text: "str | InitSpec | None") -> "InitSpec":
        if text is None:
            return cls()
        if isinstance(text, InitSpec):
            return text
        name, _, query = str(text).strip().partition("?")
        kw: dict[str, Any] = {}
        allowed = _KEYS.get(name, ()) + (("outliers",) if name not in _WITHOUT_EDGES else ())
        for part in filter(None, query.split("&")):
            key, eq, value = part.partition("=")
            if not eq or key not in allowed:
                if name not in STRATEGIES:
                    _plugin(name)                       # an unknown strategy says so first
                raise ConfigError(f"initial guess {text!r}: unknown parameter {key!r}"
                                  + (f" (takes {', '.join(allowed)})" if allowed
                                     else f" ({name} takes none)"))
            try:
                kw[key] = (int(value) if key in ("seed", "cg")
                           else float(value) if key in _FLOAT_KEYS else value)
            except ValueError:
                raise ConfigError(f"initial guess {text!r}: {key}={value!r} is not a "
                                  "number") from None
        return cls(name, **kw)

    @property
    def label(self) -> str:
        default = InitSpec()
        keys = ("outliers",) if self.strategy not in _WITHOUT_EDGES else ()
        keys += _KEYS.get(self.strategy, ())
        parts = [f"{k}={_number(getattr(self, k))}" for k in keys
                 if getattr(self, k) != getattr(default, k)]
        return self.strategy + ("?" + "&".join(parts) if parts else "")


def _number(v) -> str:
    """``v`` as the label writes it: floats by their shortest exact repr, ``2.0`` as
    ``2`` (``%g`` would round 0.99999999 to 1)."""
    if not isinstance(v, float):
        return str(v)
    text = repr(v)
    return text[:-2] if text.endswith(".0") else text


@dataclasses.dataclass(frozen=True)
class InitResult:
    """Poses in ``graph.ids`` order, the strategy's own wall time, and what it reports."""

    poses: np.ndarray
    time_s: float
    spec: InitSpec
    info: dict[str, Any] = dataclasses.field(default_factory=dict)


def _edges_for(graph: PoseGraph, spec: InitSpec, labelled: bool) -> np.ndarray:
    """Mask of the edges a graph-based strategy may use (``outliers=exclude`` drops the
    labelled injected outliers)."""
    use = np.ones(graph.n_edges, bool)
    if spec.outliers == "exclude":
        if not labelled:
            raise ConfigError(f"init {spec.label}: {graph.name or 'the graph'} has no outlier "
                              "labels to exclude")
        use &= ~graph.is_outlier
    return use


def _tree_init(graph: PoseGraph, use: np.ndarray, odometry_only: bool,
               prefer_odometry: bool) -> np.ndarray:
    sel = use & (graph.kind != EdgeKind.PRIOR)
    if odometry_only:
        sel &= graph.kind == EdgeKind.ODOMETRY
    kind = graph.kind[sel] if prefer_odometry else np.full(int(sel.sum()), EdgeKind.ODOMETRY)
    try:
        return chain_poses(graph.dim, graph.n_poses, graph.edge_i[sel], graph.edge_j[sel],
                           graph.measurements[sel], kind, root=0,
                           root_pose=np.asarray(graph.poses[0], float))
    except DisconnectedGraph as exc:
        what = "odometry edges" if odometry_only else "edges"
        raise ConfigError(f"init {'odometry' if odometry_only else 'spanning-tree'}: the "
                          f"{what} of {graph.name or 'the graph'} leave "
                          f"{exc.unreachable.size} poses unreachable from the first "
                          f"({exc.n_components} parts); use spanning-tree or chordal") from None


def _ground_truth(graph: PoseGraph, spec: InitSpec) -> np.ndarray:
    if graph.ground_truth is None:
        raise ConfigError(f"init {spec.label}: {graph.name or 'the graph'} has no ground truth")
    gt = np.asarray(graph.ground_truth, float)
    if spec.strategy == "ground-truth" or (spec.rot_deg == 0 and spec.trans_m == 0):
        return gt.copy()
    rng = np.random.default_rng(spec.seed)
    d, t = lie.tangent_size(graph.dim), graph.dim
    xi = np.zeros((graph.n_poses, d))
    xi[:, :t] = rng.normal(scale=spec.trans_m, size=(graph.n_poses, t))
    xi[:, t:] = rng.normal(scale=np.radians(spec.rot_deg), size=(graph.n_poses, d - t))
    return lie.compose(graph.dim, gt, lie.exp(graph.dim, xi))


def _from_plugin(plugin: plugins.Plugin, graph: PoseGraph, spec: InitSpec,
                 use: np.ndarray) -> np.ndarray:
    """A plugin's strategy (:func:`rbench.plugins.initial_guesses`) on the edges ``use``."""
    poses = np.asarray(plugin.obj.initial_guess(spec.strategy, graph, use), float)
    if poses.shape != np.shape(graph.poses):
        raise RbenchError(f"init {spec.label}: the {plugin.name} plugin returned poses of "
                          f"shape {poses.shape}, not {np.shape(graph.poses)}")
    return poses


def initial_poses(graph: PoseGraph, spec: "InitSpec | str | None" = None,
                  labelled: bool = False) -> InitResult:
    """The poses a run starts from under ``spec`` (module docstring), timed.
    ``labelled``: whether ``graph.is_outlier`` holds real labels (``outliers=exclude``
    needs them)."""
    spec = InitSpec.parse(spec)
    plugin = None if spec.strategy in STRATEGIES else _plugin(spec.strategy)
    t0 = time.perf_counter()
    info: dict[str, Any] = {}
    s = spec.strategy
    if s == "file":
        poses = np.asarray(graph.poses, float).copy()
    elif s in ("ground-truth", "ground-truth+noise"):
        poses = _ground_truth(graph, spec)
    elif s == "odometry":
        poses = _tree_init(graph, _edges_for(graph, spec, labelled), odometry_only=True,
                           prefer_odometry=True)
    elif s == "spanning-tree":
        poses = _tree_init(graph, _edges_for(graph, spec, labelled),
                           odometry_only=spec.edges == "odometry", prefer_odometry=False)
    elif s == "chordal":
        poses = chordal.chordal(graph, _edges_for(graph, spec, labelled))
    elif s == "robust-chordal":
        poses, info = chordal.robust_chordal(graph, _edges_for(graph, spec, labelled),
                                             chordal.RobustParams(spec.prob, spec.step,
                                                                  floor=spec.floor,
                                                                  cg=spec.cg))
        info.pop("weights")
    else:
        poses = _from_plugin(plugin, graph, spec, _edges_for(graph, spec, labelled))
    return InitResult(poses, time.perf_counter() - t0, spec, info)


def gate_fractions(graph: PoseGraph, poses: np.ndarray, labelled: bool,
                   prob: float = 0.99) -> dict:
    """Difficulty at ``poses``: the fractions of true loop closures and of injected
    outliers whose squared Mahalanobis residual ``rᵀΩr`` exceeds ``χ²(prob, dof)``.

    Without outlier labels the true loop closures are unknown: both are None (never 0).
    A graph with labels but no outliers has ``outliers_over_gate`` None."""
    x2 = graph.mahalanobis_sq(poses)
    over = x2 > chi2.ppf(prob, lie.tangent_size(graph.dim))
    loops, out = graph.loop_mask, graph.loop_mask & graph.is_outlier
    true = loops & ~graph.is_outlier
    frac = (lambda m: float(np.count_nonzero(over & m)) / int(m.sum()) if m.any() else None)
    return {"gate_prob": prob,
            "true_loops_over_gate": frac(true) if labelled else None,
            "outliers_over_gate": frac(out) if labelled else None}

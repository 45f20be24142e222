"""Seeded synthetic pose graphs with exact ground truth, for scaling studies.

Every generator is a pure function of its parameters returning a :class:`~rbench.graph.model.PoseGraph`
whose ``ground_truth`` is exact, whose measurements are the ground-truth relative poses
perturbed on the right by Gaussian tangent-space noise, and whose initial estimate
(``poses``) is the chained noisy odometry starting from ground-truth pose 0.

Noise model (all generators)
----------------------------
For an edge ``(i, j)`` with ground-truth relative pose ``T_ij = X_i^-1 X_j`` the measurement is
``Z = T_ij * Exp(eps)`` with ``eps ~ N(0, Sigma)``, ``Sigma = diag(sigma_trans^2 * I,
sigma_rot^2 * I)`` (translation first, metres and radians).  The residual at ground truth is
therefore ``r = Log(Z^-1 T_ij) = -eps`` and ``information = Sigma^-1`` makes
``r^T Omega r`` exactly chi-square with 3 (2D) or 6 (3D) degrees of freedom.  Pass
``add_noise=False`` to get exact measurements (the information is still ``Sigma^-1``).

Determinism
-----------
Each generator draws from ``np.random.default_rng(np.random.SeedSequence([seed, SALT]))``
with a fixed per-generator salt, always in the same order (topology first, then
measurement noise), so equal parameters give bit-identical arrays on a given platform.

Scale
-----
Everything is vectorized: no Python loop runs per pose or per edge.  Composing the odometry
in 3D uses a work-efficient parallel prefix scan (``O(n)`` work, ``O(log n)`` rounds of
:func:`rbench.numerics.lie.se3_compose`); in 2D the chain is exact with ``cumsum`` of angles and of
rotated increments.  10^6 poses take a few seconds; memory is dominated by the dense
``(m, d, d)`` information array of :class:`PoseGraph` (72 B per 2D edge, 288 B per 3D edge).

Synthetic dataset names
-----------------------
:func:`parse_synthetic_name` understands ``synthetic:<generator>[?key=value[&key=value...]]``,
e.g. ``"synthetic:manhattan2d?n=1000&seed=3"`` or
``"synthetic:sphere3d?rings=20&per_ring=30&sigma_rot_deg=0.5"``.  Keys are the generator's
keyword parameters (plus short aliases: ``n`` for ``n_poses``; ``rings``/``per_ring`` for
``n_rings``/``poses_per_ring``); values are Python-style ints, floats, ``true``/``false`` and
``none`` (only for parameters that accept None).  :func:`synthetic_name` writes the canonical
form that :func:`parse_synthetic_name` reads back.
"""
from __future__ import annotations

import hashlib
import inspect
import json
import math
import numbers
from typing import Any, Callable
from urllib.parse import parse_qsl, quote

import numpy as np

from rbench.numerics import lie
from rbench.errors import ConfigError
from rbench.graph.spanning_tree import chain_odometry
from rbench.graph.model import EdgeKind, PoseGraph

__all__ = [
    "manhattan_2d", "sphere_3d", "grid_3d", "GENERATORS", "generate", "parse_synthetic_name",
    "synthetic_name", "GENERATOR_VERSION",
]

#: Bumped whenever a generator's output for given parameters changes.
GENERATOR_VERSION = 1

SYNTHETIC_PREFIX = "synthetic:"

# fixed salts mixed into the seed so the generators' streams are unrelated
_SALT = {"manhattan2d": 0x4D414E48, "sphere3d": 0x53504852, "grid3d": 0x47524944}

# unit grid directions indexed by heading code 0..3 (east, north, west, south)
_DIRS = np.array([[1, 0], [0, 1], [-1, 0], [0, -1]], dtype=np.int64)
# heading angle of each code, already wrapped to [-pi, pi) as lie.wrap_angle does
_HEADINGS = np.array([0.0, 0.5 * np.pi, -np.pi, -0.5 * np.pi])


# ============================================================================ validation
def _int(name: str, v: Any, lo: int) -> int:
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, numbers.Integral):
        raise ConfigError(f"{name} must be an integer, got {v!r}")
    if v < lo:
        raise ConfigError(f"{name} must be >= {lo}, got {v}")
    return int(v)


def _float(name: str, v: Any, *, positive: bool = False, lo: float | None = None,
           hi: float | None = None) -> float:
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, numbers.Real):
        raise ConfigError(f"{name} must be a number, got {v!r}")
    v = float(v)
    if not math.isfinite(v):
        raise ConfigError(f"{name} must be finite, got {v}")
    if positive and not v > 0:
        raise ConfigError(f"{name} must be > 0, got {v}")
    if lo is not None and v < lo or hi is not None and v > hi:
        raise ConfigError(f"{name} must lie in [{lo}, {hi}], got {v}")
    return v


def _bool(name: str, v: Any) -> bool:
    if not isinstance(v, (bool, np.bool_)):
        raise ConfigError(f"{name} must be True or False, got {v!r}")
    return bool(v)


def _rng(seed: int, generator: str) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([seed, _SALT[generator]]))


# ============================================================================ assembly
def _params_of(fn: Callable, given: dict[str, Any]) -> dict[str, Any]:
    """All parameters of ``fn`` (given ones over defaults), as plain JSON types."""
    out = {}
    for k, p in inspect.signature(fn).parameters.items():
        v = given.get(k, p.default)
        if v is None or isinstance(p.default, bool):
            out[k] = None if v is None else bool(v)
        elif isinstance(p.default, float):
            out[k] = float(v)
        else:
            out[k] = int(v)
    return out


def _graph_name(generator: str, size: str, params: dict[str, Any], fn: Callable,
                structural: tuple[str, ...]) -> str:
    """``<generator>-<size>-s<seed>``, plus ``-<8 hex>`` of the other non-default parameters
    so graphs generated with different settings never share a name."""
    defaults = {k: p.default for k, p in inspect.signature(fn).parameters.items()}
    extra = {k: v for k, v in params.items()
             if k not in structural and k != "seed" and v != defaults[k]}
    name = f"{generator}-{size}-s{params['seed']}"
    if extra:
        digest = hashlib.sha256(json.dumps(extra, sort_keys=True).encode()).hexdigest()[:8]
        name += f"-{digest}"
    return name


def _assemble(dim: int, gt: np.ndarray, ei: np.ndarray, ej: np.ndarray,
              rng: np.random.Generator, sigma_trans: float, sigma_rot: float,
              add_noise: bool, name: str, meta: dict[str, Any]) -> PoseGraph:
    """Order the edges, draw measurements, chain odometry and build the graph.

    ``ei < ej`` for every edge; odometry edges are exactly ``(k, k+1)`` for all k.  Edges
    are sorted by their later end, odometry before loop closures, then by the earlier end,
    i.e. the order an online robot would produce them.
    """
    n = gt.shape[0]
    d = lie.tangent_size(dim)
    kind = np.where(ej - ei == 1, EdgeKind.ODOMETRY, EdgeKind.LOOP).astype(np.int8)
    order = np.lexsort((ei, kind, ej))
    ei, ej, kind = ei[order], ej[order], kind[order]
    sig = np.array([sigma_trans] * dim + [sigma_rot] * (d - dim))
    rel = lie.between(dim, gt[ei], gt[ej])
    if add_noise:
        eps = rng.standard_normal((ei.shape[0], d)) * sig
        meas = lie.compose(dim, rel, lie.exp(dim, eps))
    else:
        meas = rel
    odo = kind == EdgeKind.ODOMETRY
    if np.count_nonzero(odo) != n - 1:  # pragma: no cover - generator bug
        raise AssertionError("odometry edges must be exactly (k, k+1) for every k")
    poses = chain_odometry(dim, gt[0], meas[odo])
    info = np.broadcast_to(np.diag(sig ** -2.0), (ei.shape[0], d, d))
    return PoseGraph.build(dim, np.arange(n, dtype=np.int64), poses, ei, ej, meas, info,
                           kind=kind, ground_truth=gt, name=name, meta=meta)


def _meta(generator: str, params: dict[str, Any], derived: dict[str, Any]) -> dict[str, Any]:
    return {
        "generator": {"name": generator, "version": GENERATOR_VERSION, "params": params,
                      "derived": derived},
        "synthetic": synthetic_name(generator, params),
        "format": "synthetic",
    }


def _bernoulli(rng: np.random.Generator, shape, p: float) -> np.ndarray:
    return rng.random(shape) < p


# ============================================================================ generators
def manhattan_2d(n_poses: int = 1000, seed: int = 0, *, step: float = 1.0,
                 turn_prob: float = 0.3, uturn_prob: float = 0.0, bounded: bool = True,
                 extent: int | None = None, loop_prob: float = 1.0,
                 max_loops_per_pose: int = 1, sigma_trans: float = 0.05,
                 sigma_rot_deg: float = 1.0, add_noise: bool = True) -> PoseGraph:
    """A Manhattan-world grid walk with revisit loop closures, like Olson's M3500.

    The robot moves one grid cell per step.  Before each step it goes straight, turns left
    or right by 90 degrees (probability ``turn_prob / 2`` each) or turns around
    (``uturn_prob``); its heading is the direction of the step it last took, so every
    heading is a multiple of 90 degrees.  With ``bounded`` the walk is folded (reflected)
    into a square of ``extent x extent`` cells, which keeps the revisit rate, and hence the
    number of loop closures per pose, roughly independent of ``n_poses``.  A reflection can
    turn a step into a U-turn.

    Loop closures join pose ``j`` to earlier poses ``i`` in the same cell (``j - i >= 2``):
    ``max_loops_per_pose`` earlier visits of that cell are drawn uniformly (with
    replacement, duplicates dropped) and each is kept with probability ``loop_prob``.  The
    defaults give roughly 0.45-0.55 loop closures per pose, comparable to M3500 (1953 on
    3500 poses).

    Parameters
    ----------
    n_poses : int, >= 2
        Number of poses.
    seed : int, >= 0
        Random seed.
    step : float, > 0
        Cell size, metres.
    turn_prob, uturn_prob : float in [0, 1], sum <= 1
        Probabilities of a +-90 degree turn and of a 180 degree turn before a step.
    bounded : bool
        Fold the walk into an ``extent x extent`` square (True) or let it roam freely.
    extent : int >= 2 or None
        Side of the square in cells; None means ``max(2, ceil(sqrt(n_poses)))`` (about
        one visit per cell on average).  Ignored when ``bounded`` is False.
    loop_prob : float in [0, 1]
        Probability of keeping each candidate loop closure.
    max_loops_per_pose : int, >= 0
        Candidate loop closures per pose (an upper bound on loop closures ending there).
    sigma_trans : float, > 0
        Standard deviation of each translation component of the noise, metres.
    sigma_rot_deg : float, > 0
        Standard deviation of the rotation noise, degrees.
    add_noise : bool
        False gives exact measurements (and an initial estimate equal to the ground truth).

    Returns
    -------
    PoseGraph
        2D graph named ``manhattan2d-n<n_poses>-s<seed>[-<hash of other settings>]``.
    """
    given = dict(locals())
    n = _int("n_poses", n_poses, 2)
    seed = _int("seed", seed, 0)
    step = _float("step", step, positive=True)
    turn_prob = _float("turn_prob", turn_prob, lo=0.0, hi=1.0)
    uturn_prob = _float("uturn_prob", uturn_prob, lo=0.0, hi=1.0)
    if turn_prob + uturn_prob > 1.0:
        raise ConfigError(f"turn_prob + uturn_prob must be <= 1, got {turn_prob + uturn_prob}")
    bounded = _bool("bounded", bounded)
    if extent is not None:
        extent = _int("extent", extent, 2)
    loop_prob = _float("loop_prob", loop_prob, lo=0.0, hi=1.0)
    kmax = _int("max_loops_per_pose", max_loops_per_pose, 0)
    sigma_trans = _float("sigma_trans", sigma_trans, positive=True)
    sigma_rot_deg = _float("sigma_rot_deg", sigma_rot_deg, positive=True)
    add_noise = _bool("add_noise", add_noise)
    params = _params_of(manhattan_2d, given)
    L = extent if extent is not None else max(2, math.ceil(math.sqrt(n)))

    rng = _rng(seed, "manhattan2d")
    # --- walk: turn codes 0 straight, 1 left, 2 right, 3 U-turn, one per step
    cum = np.array([1.0 - turn_prob - uturn_prob, 1.0 - 0.5 * turn_prob - uturn_prob,
                    1.0 - uturn_prob])
    code = np.searchsorted(cum, rng.random(n - 1), side="right")
    heading = np.cumsum(np.array([0, 1, -1, 2], dtype=np.int64)[code]) % 4
    cells = np.empty((n, 2), dtype=np.int64)
    cells[0] = (L - 1) // 2 if bounded else 0
    np.cumsum(_DIRS[heading], axis=0, out=cells[1:])
    cells[1:] += cells[0]
    if bounded:  # triangle-wave fold into 0..L-1: unit steps stay unit steps
        period = 2 * (L - 1)
        cells = (L - 1) - np.abs(np.mod(cells, period) - (L - 1))
    mv = np.diff(cells, axis=0)
    hcode = (1 - mv[:, 0]) * (mv[:, 0] != 0) + (2 - mv[:, 1]) * (mv[:, 1] != 0)
    hcode = np.concatenate([hcode[:1], hcode])
    gt = np.column_stack([step * cells.astype(float), _HEADINGS[hcode]])

    # --- loop closures: earlier visits of the same cell
    span = cells.max(axis=0) - cells.min(axis=0) + 1
    key = (cells[:, 0] - cells[:, 0].min()) * span[1] + (cells[:, 1] - cells[:, 1].min())
    order = np.argsort(key, kind="stable")  # by cell, then by time
    ks = key[order]
    new_group = np.concatenate([[True], ks[1:] != ks[:-1]])
    gstart = np.maximum.accumulate(np.where(new_group, np.arange(n), 0))
    rank = np.arange(n) - gstart                      # earlier visits of this cell
    u = rng.random((n, kmax))
    keep = _bernoulli(rng, (n, kmax), loop_prob) & (rank[:, None] > 0)
    off = np.minimum((u * rank[:, None]).astype(np.int64), np.maximum(rank - 1, 0)[:, None])
    li = order[gstart[:, None] + off][keep]
    lj = np.broadcast_to(order[:, None], keep.shape)[keep]
    ok = lj - li >= 2
    pair = np.unique(lj[ok] * n + li[ok])
    lj, li = pair // n, pair % n

    odo = np.arange(n - 1, dtype=np.int64)
    ei = np.concatenate([odo, li])
    ej = np.concatenate([odo + 1, lj])
    name = _graph_name("manhattan2d", f"n{n}", params, manhattan_2d, ("n_poses",))
    meta = _meta("manhattan2d", params, {"extent": L if bounded else None})
    return _assemble(2, gt, ei, ej, rng, sigma_trans, np.deg2rad(sigma_rot_deg), add_noise,
                     name, meta)


def sphere_3d(n_rings: int = 50, poses_per_ring: int = 50, seed: int = 0, *,
              radius: float = 50.0, loop_prob: float = 1.0, sigma_trans: float = 0.05,
              sigma_rot_deg: float = 1.0, add_noise: bool = True) -> PoseGraph:
    """A robot driving rings of latitude on a sphere, like sphere2500.

    Ring ``r`` (``0..n_rings-1``, south to north) lies at latitude
    ``-90 + 180 (r + 1) / (n_rings + 1)`` degrees, so the poles are never visited; pose
    ``k`` of a ring is at longitude ``360 k / poses_per_ring`` degrees.  Pose index is
    ``r * poses_per_ring + k``; odometry joins consecutive indices (the last pose of a ring
    to the first of the next).  Each pose of ring ``r >= 1`` has a loop closure to the pose
    at the same longitude on ring ``r - 1`` (kept with probability ``loop_prob``), giving
    ``(n_rings - 1) * poses_per_ring`` loop closures by default.

    Orientation: body x is the direction of travel (east along the ring), body z the
    outward normal of the sphere, body y = z x x (north).

    Parameters
    ----------
    n_rings : int, >= 2
        Number of rings of latitude.
    poses_per_ring : int, >= 3
        Poses on each ring.
    seed : int, >= 0
        Random seed.
    radius : float, > 0
        Sphere radius, metres.
    loop_prob : float in [0, 1]
        Probability of keeping each ring-to-ring loop closure.
    sigma_trans : float, > 0
        Standard deviation of each translation component of the noise, metres.
    sigma_rot_deg : float, > 0
        Standard deviation of each rotation-vector component of the noise, degrees.
    add_noise : bool
        False gives exact measurements (and an initial estimate equal to the ground truth).

    Returns
    -------
    PoseGraph
        3D graph named ``sphere3d-<n_rings>x<poses_per_ring>-s<seed>[-<hash>]``.
    """
    given = dict(locals())
    R = _int("n_rings", n_rings, 2)
    P = _int("poses_per_ring", poses_per_ring, 3)
    seed = _int("seed", seed, 0)
    radius = _float("radius", radius, positive=True)
    loop_prob = _float("loop_prob", loop_prob, lo=0.0, hi=1.0)
    sigma_trans = _float("sigma_trans", sigma_trans, positive=True)
    sigma_rot_deg = _float("sigma_rot_deg", sigma_rot_deg, positive=True)
    add_noise = _bool("add_noise", add_noise)
    params = _params_of(sphere_3d, given)
    n = R * P

    phi = np.repeat(-0.5 * np.pi + np.pi * (np.arange(R) + 1.0) / (R + 1.0), P)
    lam = np.tile(2.0 * np.pi * np.arange(P) / P, R)
    cp, sp, cl, sl = np.cos(phi), np.sin(phi), np.cos(lam), np.sin(lam)
    z_ax = np.column_stack([cp * cl, cp * sl, sp])
    x_ax = np.column_stack([-sl, cl, np.zeros(n)])
    y_ax = np.cross(z_ax, x_ax)
    rot = np.stack([x_ax, y_ax, z_ax], axis=-1)  # columns are the body axes
    gt = np.concatenate([radius * z_ax, lie.rotmat_to_quat(rot)], axis=1)

    rng = _rng(seed, "sphere3d")
    lj = np.arange(P, n, dtype=np.int64)
    lj = lj[_bernoulli(rng, lj.shape[0], loop_prob)]
    odo = np.arange(n - 1, dtype=np.int64)
    ei = np.concatenate([odo, lj - P])
    ej = np.concatenate([odo + 1, lj])
    name = _graph_name("sphere3d", f"{R}x{P}", params, sphere_3d,
                       ("n_rings", "poses_per_ring"))
    meta = _meta("sphere3d", params, {"n_poses": n})
    return _assemble(3, gt, ei, ej, rng, sigma_trans, np.deg2rad(sigma_rot_deg), add_noise,
                     name, meta)


def grid_3d(nx: int = 10, ny: int = 10, nz: int = 10, seed: int = 0, *,
            spacing: float = 1.0, loop_prob: float = 1.0, sigma_trans: float = 0.05,
            sigma_rot_deg: float = 1.0, add_noise: bool = True) -> PoseGraph:
    """A boustrophedon (snake) trajectory through a 3D lattice, like smallGrid3D.

    The robot visits every cell of an ``nx x ny x nz`` lattice exactly once: rows along x
    alternate direction, the rows of a layer are swept along y, alternating direction from
    layer to layer, and layers are stacked along z, so consecutive poses are always lattice
    neighbours.  Every pair of lattice neighbours that are not consecutive in time is a
    loop closure (kept with probability ``loop_prob``).

    Orientation: yaw-only (body z = world z); the body x axis points along the last
    horizontal step (vertical steps keep the previous yaw), so yaw is a multiple of 90
    degrees.

    Parameters
    ----------
    nx, ny, nz : int, >= 1, product >= 2
        Lattice size in cells.
    seed : int, >= 0
        Random seed.
    spacing : float, > 0
        Lattice spacing, metres.
    loop_prob : float in [0, 1]
        Probability of keeping each loop closure.
    sigma_trans : float, > 0
        Standard deviation of each translation component of the noise, metres.
    sigma_rot_deg : float, > 0
        Standard deviation of each rotation-vector component of the noise, degrees.
    add_noise : bool
        False gives exact measurements (and an initial estimate equal to the ground truth).

    Returns
    -------
    PoseGraph
        3D graph named ``grid3d-<nx>x<ny>x<nz>-s<seed>[-<hash>]``.
    """
    given = dict(locals())
    nx, ny, nz = _int("nx", nx, 1), _int("ny", ny, 1), _int("nz", nz, 1)
    n = nx * ny * nz
    if n < 2:
        raise ConfigError(f"grid_3d needs at least 2 cells, got {nx}x{ny}x{nz}")
    seed = _int("seed", seed, 0)
    spacing = _float("spacing", spacing, positive=True)
    loop_prob = _float("loop_prob", loop_prob, lo=0.0, hi=1.0)
    sigma_trans = _float("sigma_trans", sigma_trans, positive=True)
    sigma_rot_deg = _float("sigma_rot_deg", sigma_rot_deg, positive=True)
    add_noise = _bool("add_noise", add_noise)
    params = _params_of(grid_3d, given)

    t = np.arange(n, dtype=np.int64)
    layer, s = np.divmod(t, nx * ny)
    row, col = np.divmod(s, nx)
    y = np.where(layer % 2 == 0, row, ny - 1 - row)
    x = np.where((layer * ny + row) % 2 == 0, col, nx - 1 - col)
    cells = np.column_stack([x, y, layer])

    mv = np.diff(cells, axis=0)
    horiz = mv[:, 2] == 0
    hcode = (1 - mv[:, 0]) * (mv[:, 0] != 0) + (2 - mv[:, 1]) * (mv[:, 1] != 0)
    first = hcode[np.argmax(horiz)] if np.any(horiz) else 0
    hcode = np.concatenate([[first], hcode])
    valid = np.concatenate([[True], horiz])
    hcode = hcode[np.maximum.accumulate(np.where(valid, t, 0))]  # forward-fill vertical steps
    half = 0.5 * _HEADINGS[hcode]
    quat = lie.quat_normalize(np.column_stack([np.zeros((n, 2)), np.sin(half), np.cos(half)]))
    gt = np.concatenate([spacing * cells.astype(float), quat], axis=1)

    cell_t = np.empty((nx, ny, nz), dtype=np.int64)
    cell_t[x, y, layer] = t
    a = np.concatenate([cell_t[:-1].ravel(), cell_t[:, :-1].ravel(), cell_t[:, :, :-1].ravel()])
    b = np.concatenate([cell_t[1:].ravel(), cell_t[:, 1:].ravel(), cell_t[:, :, 1:].ravel()])
    li, lj = np.minimum(a, b), np.maximum(a, b)
    nonconsec = lj - li >= 2
    li, lj = li[nonconsec], lj[nonconsec]
    rng = _rng(seed, "grid3d")
    keep = _bernoulli(rng, li.shape[0], loop_prob)
    li, lj = li[keep], lj[keep]

    odo = np.arange(n - 1, dtype=np.int64)
    ei = np.concatenate([odo, li])
    ej = np.concatenate([odo + 1, lj])
    name = _graph_name("grid3d", f"{nx}x{ny}x{nz}", params, grid_3d, ("nx", "ny", "nz"))
    meta = _meta("grid3d", params, {"n_poses": n})
    return _assemble(3, gt, ei, ej, rng, sigma_trans, np.deg2rad(sigma_rot_deg), add_noise,
                     name, meta)


# ============================================================================ registry
GENERATORS: dict[str, Callable[..., PoseGraph]] = {
    "manhattan2d": manhattan_2d,
    "sphere3d": sphere_3d,
    "grid3d": grid_3d,
}

#: short query-string keys accepted by :func:`parse_synthetic_name`
_ALIASES: dict[str, dict[str, str]] = {
    "manhattan2d": {"n": "n_poses"},
    "sphere3d": {"rings": "n_rings", "per_ring": "poses_per_ring"},
    "grid3d": {},
}


def _lookup(name: str) -> Callable[..., PoseGraph]:
    try:
        return GENERATORS[name]
    except (KeyError, TypeError):
        raise ConfigError(f"unknown generator {name!r}; known: "
                          f"{', '.join(sorted(GENERATORS))}") from None


def generate(name: str, **params: Any) -> PoseGraph:
    """Run the generator registered as ``name`` with keyword ``params``.

    ``name`` may also be a full ``synthetic:...`` name (see :func:`parse_synthetic_name`);
    explicit ``params`` then override the ones in its query string.

    Raises
    ------
    ConfigError
        Unknown generator, unknown parameter or invalid parameter value.
    """
    if isinstance(name, str) and name.startswith(SYNTHETIC_PREFIX):
        name, parsed = parse_synthetic_name(name)
        params = {**parsed, **params}
    fn = _lookup(name)
    try:
        inspect.signature(fn).bind(**params)
    except TypeError as exc:
        raise ConfigError(f"generator {name!r}: {exc}") from None
    return fn(**params)


def _parse_value(gen: str, key: str, text: str, default: Any) -> Any:
    low = text.strip().lower()
    try:
        if isinstance(default, bool):
            if low in ("true", "1", "yes", "on"):
                return True
            if low in ("false", "0", "no", "off"):
                return False
            raise ValueError
        if default is None:  # optional integer (manhattan2d extent)
            return None if low in ("none", "null", "") else int(low)
        if isinstance(default, int):
            return int(low)
        if isinstance(default, float):
            return float(low)
    except ValueError:
        pass
    raise ConfigError(f"synthetic:{gen}: bad value {text!r} for {key}")


def parse_synthetic_name(name: str) -> tuple[str, dict[str, Any]]:
    """Split a synthetic dataset name into a generator name and its keyword parameters.

    Syntax: ``synthetic:<generator>[?key=value[&key=value...]]`` where ``<generator>`` is a
    key of :data:`GENERATORS` and each key is one of its keyword parameters or an alias
    (``manhattan2d``: ``n`` = ``n_poses``; ``sphere3d``: ``rings`` = ``n_rings``,
    ``per_ring`` = ``poses_per_ring``).  Values are converted to the type of the
    parameter's default: integers (``1000``), floats (``0.05``, ``1e-3``), booleans
    (``true``/``false``/``1``/``0``) and ``none`` for ``extent``.  Values are
    percent-decoded.  Parameters left out take the generator's defaults.

    Examples
    --------
    >>> parse_synthetic_name("synthetic:manhattan2d?n=1000&seed=3")
    ('manhattan2d', {'n_poses': 1000, 'seed': 3})

    Raises
    ------
    ConfigError
        Missing prefix, unknown generator, unknown or repeated key, or an unparsable value.
        Value ranges are checked by the generator itself.
    """
    if not isinstance(name, str) or not name.startswith(SYNTHETIC_PREFIX):
        raise ConfigError(f"not a synthetic dataset name (expected "
                          f"'{SYNTHETIC_PREFIX}<generator>?key=value&...'): {name!r}")
    body = name[len(SYNTHETIC_PREFIX):]
    gen, _, query = body.partition("?")
    fn = _lookup(gen)
    sig = inspect.signature(fn).parameters
    aliases = _ALIASES.get(gen, {})
    try:
        items = parse_qsl(query, keep_blank_values=True, strict_parsing=bool(query))
    except ValueError as exc:
        raise ConfigError(f"{name!r}: malformed query string ({exc})") from None
    params: dict[str, Any] = {}
    for key, text in items:
        canon = aliases.get(key, key)
        if canon not in sig:
            raise ConfigError(f"{name!r}: unknown parameter {key!r} for {gen}; known: "
                              f"{', '.join(list(sig) + list(aliases))}")
        if canon in params:
            raise ConfigError(f"{name!r}: parameter {canon!r} given twice")
        params[canon] = _parse_value(gen, key, text, sig[canon].default)
    return gen, params


def synthetic_name(generator: str, params: dict[str, Any] | None = None) -> str:
    """Canonical ``synthetic:`` name of a generator call: parameters that differ from the
    defaults, in signature order (inverse of :func:`parse_synthetic_name`)."""
    fn = _lookup(generator)
    params = params or {}
    parts = []
    for key, p in inspect.signature(fn).parameters.items():
        if key not in params:
            continue
        if params[key] == p.default and p.kind is not p.POSITIONAL_OR_KEYWORD:
            continue  # keyword-only settings at their default are left out
        v = params[key]
        text = ("true" if v else "false") if isinstance(v, (bool, np.bool_)) else (
            "none" if v is None else repr(v.item() if isinstance(v, np.generic) else v))
        parts.append(f"{key}={quote(text, safe='.-+')}")
    return f"{SYNTHETIC_PREFIX}{generator}" + ("?" + "&".join(parts) if parts else "")

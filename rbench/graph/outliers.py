"""Outlier injection: append false loop closures to a pose graph, with ground-truth labels.

This module is pure (no file I/O, no CLI, no solver imports): :func:`inject` takes a
:class:`~rbench.graph.model.PoseGraph` and an :class:`OutlierSpec` and returns a new graph whose
extra edges are loop closures (``kind == EdgeKind.LOOP``) flagged ``is_outlier == True``,
appended after the original edges, which are kept unchanged.

Ratio definition
----------------
R is the fraction of loop closures in the corrupted graph that are outliers;
n_out = round(R·L/(1−R)) where L is the number of loop closures in the original graph;
0 ≤ R < 1.

(So ``R = 0.5`` adds ``L`` outliers and ``R = 0.8`` adds ``4 L``.  The rounding is half up,
applied after rounding ``R·L/(1−R)`` to 9 decimals so that floating-point noise at an
exact tie does not decide it.  A graph without loop closures gets no outliers from a ratio;
use ``count`` instead.)

Models (where the two endpoints are)
------------------------------------
Endpoints are vertex *indices* ``0 .. n-1`` (not file ids), and always ``|i - j| >= 2`` so
an outlier is never mistaken for odometry (ids are strictly increasing, so the file-id
gap is at least the index gap).

``"random"``
    ``(i, j)`` uniform over all ordered pairs with ``|i - j| >= 2`` (rejection sampling in
    vectorized rounds).
``"local"``
    ``i`` uniform over the poses that have a partner, then ``j`` uniform over
    ``[i - window, i + window]`` clipped to ``0 .. n-1``, excluding ``|i - j| < 2``; the
    pair is then swapped with probability 1/2.  Models false loop closures between places
    visited a short time apart (odometry-like drift confusions).
``"group"`` / ``"local-group"``
    Perceptual aliasing: a group starting at ``(i, j)`` produces the run
    ``(i + k, j + k)``, ``k = 0 .. g-1`` (``g = group_size``), all sharing one measurement
    and one information matrix.  The start pair is drawn as in ``"random"`` /
    ``"local"`` over the start positions ``0 .. n-g`` so every member is a valid index.
    The last group is truncated so that the total is exactly ``n_out``.

Pairs are never sorted: the ``"random"`` and ``"group"`` models draw ordered pairs, so both
orders are equally likely; for the local models a fair coin decides the order.  Outliers
may coincide with an existing edge's pair or with each other (no de-duplication): they are
independent draws, and a false loop closure between two poses that also share a true one
is still a false measurement.

Measurements
------------
``"uniform"``
    Rotation uniformly random: Haar measure on SO(3) (a normalized 4-vector of standard
    normals, stored ``[qx, qy, qz, qw]`` with ``qw >= 0``), uniform angle in ``[-pi, pi)``
    in 2D.  Translation: each component uniform in ``[-L_a, L_a]`` where ``L_a`` (metres)
    is the extent ``max - min`` of the reference trajectory's positions on axis ``a``.
    This covers every relative translation the trajectory can produce in the world axes;
    an axis on which the reference is flat (``L_a = 0``) gets zero translation.
``"gaussian"``
    Near-identity outliers, which are hard to spot by their residual alone: translation
    components i.i.d. ``N(0, sigma_trans^2)`` (metres), rotation ``Exp(omega)`` with
    ``omega`` i.i.d. ``N(0, sigma_rot^2)`` per axis (``sigma_rot = sigma_rot_deg`` in
    radians; in 2D ``theta ~ N(0, sigma_rot^2)`` wrapped to ``[-pi, pi)``).  The translation
    is set directly, not through the SE(n) exponential.

Information
-----------
``"copy"`` takes, per group, the information matrix of a loop closure of the original
graph chosen uniformly at random (edges already labelled outliers excluded); a graph
without loop closures lends its odometry informations instead.  An explicit sequence is
either the diagonal (``d`` values) or the row-major upper triangle (``d(d+1)/2`` values:
``I00, I01, .., I0d, I11, I12, ..``, g2o's order) of the ``d x d`` information of the
residual in rbench's tangent order (translation first, then rotation).

Determinism
-----------
All draws come from one ``numpy.random.Generator`` seeded with
``SeedSequence([spec.seed, _SALT])`` (PCG64, platform independent) and are made in a fixed
order: per round, start pairs, pair order coin, measurements, informations.  The same graph,
spec and reference therefore give identical arrays bit for bit.  Changing the salt or the
draw order changes every injected graph and must bump :data:`SPEC_VERSION`.
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from rbench.numerics import chi2, lie
from rbench.choices import OUTLIER_MEASUREMENTS as MEASUREMENTS, OUTLIER_MODELS as MODELS
from rbench.choices import OUTLIER_PRESETS
from rbench.errors import ConfigError, check_keys
from rbench.graph.model import EdgeKind, PoseGraph, information_problems

__all__ = ["OutlierSpec", "SPEC_VERSION", "MODELS", "MEASUREMENTS", "OUTLIER_PRESETS",
           "model_name", "n_outliers_for", "information_matrix", "inject", "outlier_spec", "preset_spec"]

#: Version of the spec's dict form *and* of the sampling procedure (salt, draw order).
SPEC_VERSION = 1
#: how a group's size is chosen: every group ``group_size`` (the last truncated), or each
#: group 1 or ``group_size`` with equal odds (riSAM's "mixed")
GROUP_SIZES = ("fixed", "mixed")
#: the consistency test of ``reject_consistent``: rbench's (every edge of a group must have
#: ``x² >= chi2.ppf(p, d)``) or riSAM's (the group's first edge must have the *norm*
#: ``x >= chi2.ppf(p, d)``, as ``g2o-2-irl`` compares it)
REJECT_TESTS = ("chi2", "risam")
#: the poses the consistency test and the radius use: ``auto`` (ground truth, else the
#: graph's initial poses) or the clean graph's least-squares optimum X* (riSAM's)
CONSISTENT_WITH = ("auto", "clean-optimum")
#: fields added after SPEC_VERSION 1: left out of :meth:`OutlierSpec.to_dict` at their
#: defaults, so every earlier spec keeps its dict, hash and draws
_NEW_FIELDS = {"radius": None, "group_sizes": "fixed", "reject_test": "chi2",
               "consistent_with": "auto"}

_SALT = 0x6F75746C  # ASCII "outl"; fixed for SPEC_VERSION 1
_MAX_PAIR_ROUNDS = 200     # acceptance per round >= 2/9, so failure odds < (7/9)^200
_MAX_REJECT_ROUNDS = 32    # rounds of redraws of candidates consistent with the reference
_MAX_REJECT_FACTOR = 64    # candidates per missing group in late rounds
_MAX_CANDIDATES = 1 << 18  # cap on candidates per round (memory), unless more are missing


# ----------------------------------------------------------------------------- spec
def _is_int(x) -> bool:
    return isinstance(x, (int, np.integer)) and not isinstance(x, (bool, np.bool_))


def _is_real(x) -> bool:
    return isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(
        x, (bool, np.bool_))


@dataclasses.dataclass(frozen=True)
class OutlierSpec:
    """What outliers to inject.  Validated on construction (:class:`ConfigError`).

    Parameters
    ----------
    ratio : float or None
        ``R``, the fraction of loop closures in the corrupted graph that are outliers,
        ``0 <= R < 1`` (see the module docstring for ``n_out``).  Exactly one of
        ``ratio`` and ``count`` must be given.
    count : int or None
        Absolute number of outliers, ``>= 0``.
    seed : int
        Non-negative seed; with the graph it fixes every draw.
    model : {"random", "local", "group", "local-group"}
        Where the endpoints are (module docstring).
    window : int
        Half width, in vertex indices, of the second endpoint's window for the local
        models; ``>= 2``.  Ignored by the others.
    group_size : int
        Length ``g >= 1`` of the runs of the group models.  Ignored by the others.
    measurement : {"uniform", "gaussian"}
        How the relative pose is drawn (module docstring).
    sigma_trans : float
        Standard deviation of each translation component for ``"gaussian"``, metres.
    sigma_rot_deg : float
        Standard deviation of each rotation-vector component for ``"gaussian"``, degrees.
    information : "copy", float or sequence of float
        ``"copy"``, one number ``c`` (``c·I``, any dimension), a diagonal (``d`` values)
        or a row-major upper triangle (``d(d+1)/2`` values) in tangent order.  Stored as
        a tuple.
    reject_consistent : bool
        Redraw candidates (whole groups) that the reference would accept as inliers:
        a candidate is rejected if ``r^T Omega r < chi2.ppf(reject_prob, d)`` for any
        of its edges, with ``r = Log(Z^-1 X_i^-1 X_j)`` evaluated at the reference poses.
    reject_prob : float
        Quantile of the chi-square test, ``0 < p < 1``.
    radius : float or None
        "Close" outliers: redraw a group whose first edge's endpoints are farther apart
        than ``radius`` metres at the reference poses (riSAM's ``--close_outliers``,
        10 m).  None: anywhere.
    group_sizes : {"fixed", "mixed"}
        Group models: every group ``group_size`` long, or each 1 or ``group_size`` with
        equal odds (riSAM's ``--mixed``).
    reject_test : {"chi2", "risam"}
        The consistency test of ``reject_consistent`` (:data:`REJECT_TESTS`).
    consistent_with : {"auto", "clean-optimum"}
        The poses the consistency test and ``radius`` are evaluated at
        (:data:`CONSISTENT_WITH`); ``clean-optimum`` needs the caller to hand
        :func:`inject` the optimum (the run layer does: :func:`rbench.graph.instance.build`'s
        ``optimum``).
    """

    ratio: float | None = None
    count: int | None = None
    seed: int = 0
    model: str = "random"
    window: int = 20
    group_size: int = 5
    measurement: str = "uniform"
    sigma_trans: float = 0.3
    sigma_rot_deg: float = 10.0
    information: str | float | tuple = "copy"
    reject_consistent: bool = False
    reject_prob: float = 0.99
    radius: float | None = None
    group_sizes: str = "fixed"
    reject_test: str = "chi2"
    consistent_with: str = "auto"

    def __post_init__(self):
        fix = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731
        if (self.ratio is None) == (self.count is None):
            raise ConfigError("outliers: give exactly one of 'ratio' and 'count'")
        if self.ratio is not None:
            if not _is_real(self.ratio) or not (0.0 <= float(self.ratio) < 1.0):
                raise ConfigError(
                    f"outliers: ratio must be a number in [0, 1), got {self.ratio!r}")
            fix("ratio", float(self.ratio))
        if self.count is not None:
            if not _is_int(self.count) or self.count < 0:
                raise ConfigError(
                    f"outliers: count must be a non-negative integer, got {self.count!r}")
            fix("count", int(self.count))
        if not _is_int(self.seed) or self.seed < 0:
            raise ConfigError(f"outliers: seed must be a non-negative integer, got {self.seed!r}")
        fix("seed", int(self.seed))
        if self.model not in MODELS:
            raise ConfigError(f"outliers: unknown model {self.model!r}; expected one of "
                              f"{', '.join(MODELS)}")
        if not _is_int(self.window) or self.window < 2:
            raise ConfigError(f"outliers: window must be an integer >= 2, got {self.window!r}")
        fix("window", int(self.window))
        if not _is_int(self.group_size) or self.group_size < 1:
            raise ConfigError(
                f"outliers: group_size must be an integer >= 1, got {self.group_size!r}")
        fix("group_size", int(self.group_size))
        if self.measurement not in MEASUREMENTS:
            raise ConfigError(f"outliers: unknown measurement {self.measurement!r}; expected "
                              f"one of {', '.join(MEASUREMENTS)}")
        for name in ("sigma_trans", "sigma_rot_deg"):
            v = getattr(self, name)
            if not _is_real(v) or not math.isfinite(v) or v < 0:
                raise ConfigError(f"outliers: {name} must be a finite number >= 0, got {v!r}")
            fix(name, float(v))
        if isinstance(self.information, str):
            if self.information != "copy":
                raise ConfigError(f"outliers: information must be 'copy' or a sequence of "
                                  f"numbers, got {self.information!r}")
        else:
            try:
                vals = np.asarray(self.information, dtype=float)
            except (TypeError, ValueError):
                raise ConfigError(f"outliers: information must be 'copy' or a sequence of "
                                  f"numbers, got {self.information!r}") from None
            if vals.ndim == 0:
                vals = vals[None]                  # one number: isotropic, c * I
            if vals.ndim != 1 or vals.size not in (1, 3, 6, 21):
                raise ConfigError(
                    "outliers: explicit information needs 1 value (isotropic), 3 or 6 values "
                    "(2D diagonal or upper triangle) or 6 or 21 values (3D diagonal or upper "
                    f"triangle), got shape {vals.shape}")
            if not np.all(np.isfinite(vals)):
                raise ConfigError("outliers: explicit information holds NaN or infinite values")
            fix("information", tuple(float(v) for v in vals))
        if not isinstance(self.reject_consistent, (bool, np.bool_)):
            raise ConfigError(f"outliers: reject_consistent must be a boolean, got "
                              f"{self.reject_consistent!r}")
        fix("reject_consistent", bool(self.reject_consistent))
        if not _is_real(self.reject_prob) or not (0.0 < float(self.reject_prob) < 1.0):
            raise ConfigError(
                f"outliers: reject_prob must be in (0, 1), got {self.reject_prob!r}")
        fix("reject_prob", float(self.reject_prob))
        if self.radius is not None:
            if not _is_real(self.radius) or not math.isfinite(self.radius) or self.radius <= 0:
                raise ConfigError(f"outliers: radius must be a positive number of metres, got "
                                  f"{self.radius!r}")
            fix("radius", float(self.radius))
        for name, allowed in (("group_sizes", GROUP_SIZES), ("reject_test", REJECT_TESTS),
                              ("consistent_with", CONSISTENT_WITH)):
            if getattr(self, name) not in allowed:
                raise ConfigError(f"outliers: {name} must be one of {', '.join(allowed)}, "
                                  f"got {getattr(self, name)!r}")

    @property
    def is_group(self) -> bool:
        """True for the models that place runs of ``group_size`` outliers."""
        return self.model in ("group", "local-group")

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready dict of every field plus ``"version"`` (:data:`SPEC_VERSION`);
        the fields added later (``radius``, ``group_sizes``, ``reject_test``,
        ``consistent_with``) only when they differ from their defaults."""
        d: dict[str, Any] = {"version": SPEC_VERSION}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name in _NEW_FIELDS and v == _NEW_FIELDS[f.name]:
                continue                      # earlier specs keep their dict and hash
            d[f.name] = list(v) if isinstance(v, tuple) else v
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "OutlierSpec":
        """Inverse of :meth:`to_dict`.  ``"version"`` is optional (defaults to the current
        one); extra keys written by :func:`inject` into graph meta (``n_outliers``,
        ``n_original_loops``, ``reference``) are ignored; any other unknown key is an error.
        """
        if not isinstance(d, Mapping):
            raise ConfigError(f"outliers: expected a mapping, got {type(d).__name__}")
        d = dict(d)
        version = d.pop("version", SPEC_VERSION)
        if version != SPEC_VERSION:
            raise ConfigError(f"outliers: spec version {version!r} is not supported "
                              f"(this rbench reads version {SPEC_VERSION})")
        for k in _META_KEYS:
            d.pop(k, None)
        d = check_keys(cls, d, "outliers")
        if isinstance(d.get("information"), list):
            d["information"] = tuple(d["information"])
        return cls(**d)


_META_KEYS = ("n_outliers", "n_original_loops", "reference")


def outlier_spec(model: str = "random", **fields) -> OutlierSpec:
    """``OutlierSpec(model=model, **fields)``, or for a preset name
    (:data:`OUTLIER_PRESETS`) :func:`preset_spec`: the one door for a ``--model`` /
    ``[outliers] model`` value."""
    if model in OUTLIER_PRESETS:
        return preset_spec(model, **fields)
    return OutlierSpec(model=model, **fields)


def preset_spec(name: str, **given) -> OutlierSpec:
    """The :class:`OutlierSpec` of the preset ``name`` (:data:`OUTLIER_PRESETS`) with
    ``given`` fields (``ratio`` or ``count``, ``seed``, ``group_size``, ...); a given field
    the preset fixes to another value is a :class:`ConfigError` (a preset is one model)."""
    if name not in OUTLIER_PRESETS:
        raise ConfigError(f"outliers: unknown model preset {name!r}; known: "
                          f"{', '.join(OUTLIER_PRESETS)}")
    fixed = OUTLIER_PRESETS[name]
    clash = sorted(k for k, v in given.items()
                   if k in fixed and v is not None and _canon(k, v) != _canon(k, fixed[k]))
    if clash:
        raise ConfigError(f"outliers: model {name!r} fixes {', '.join(clash)} "
                          f"({', '.join(f'{k}={fixed[k]!r}' for k in clash)})")
    return OutlierSpec(**{**{k: v for k, v in given.items() if v is not None}, **fixed})


#: the fields a preset leaves to the user (how many, which draw, how long a group)
PRESET_FREE = ("ratio", "count", "seed", "group_size")


def model_name(spec: "OutlierSpec | Mapping[str, Any]") -> str:
    """The name ``spec``'s model goes by in labels (``rbench check`` ids, ...): the
    :data:`OUTLIER_PRESETS` name it is an instance of -- every field the preset fixes as
    fixed, every other field but :data:`PRESET_FREE` at its default -- else its
    ``model``."""
    if not isinstance(spec, OutlierSpec):
        spec = OutlierSpec.from_dict(spec)
    default = {f.name: f.default for f in dataclasses.fields(OutlierSpec)}
    for name, fixed in OUTLIER_PRESETS.items():
        if all(_canon(f.name, getattr(spec, f.name)) == _canon(f.name, fixed[f.name])
               if f.name in fixed else
               f.name in PRESET_FREE or getattr(spec, f.name) == default[f.name]
               for f in dataclasses.fields(OutlierSpec)):
            return name
    return spec.model


def _canon(name: str, v):
    return tuple(float(x) for x in np.atleast_1d(v)) if name == "information" else v


def n_outliers_for(spec: OutlierSpec, n_loops: int) -> int:
    """Number of outliers ``spec`` asks for in a graph with ``n_loops`` loop closures.

    Parameters
    ----------
    spec : OutlierSpec
    n_loops : int
        ``L``, loop closures of the original graph (``>= 0``).

    Returns
    -------
    int
        ``count``, or ``round(R L / (1 - R))`` rounded half up (module docstring), so
        that the corrupted graph's fraction of outlier loop closures is as close to ``R``
        as an integer allows.
    """
    if not isinstance(spec, OutlierSpec):
        raise ConfigError(f"outliers: expected an OutlierSpec, got {type(spec).__name__}")
    if not _is_int(n_loops) or n_loops < 0:
        raise ConfigError(f"outliers: n_loops must be a non-negative integer, got {n_loops!r}")
    if spec.count is not None:
        return spec.count
    x = round(spec.ratio * int(n_loops) / (1.0 - spec.ratio), 9)
    return int(math.floor(x + 0.5))


def information_matrix(spec: OutlierSpec, dim: int) -> np.ndarray | None:
    """The ``(d, d)`` explicit information of ``spec`` for a ``dim``-D graph, or None for
    ``"copy"``.

    Raises
    ------
    ConfigError
        If the number of values fits neither the diagonal nor the upper triangle of
        ``d = 3`` (2D) or ``6`` (3D), or the matrix is not positive definite.
    """
    if isinstance(spec.information, str):
        return None
    d = lie.tangent_size(dim)
    vals = np.asarray(spec.information, dtype=float)
    if vals.size == 1:
        M = float(vals[0]) * np.eye(d)
    elif vals.size == d:
        M = np.diag(vals)
    elif vals.size == d * (d + 1) // 2:
        M = np.zeros((d, d))
        iu = np.triu_indices(d)
        M[iu] = vals
        M = M + np.triu(M, 1).T
    else:
        raise ConfigError(
            f"outliers: explicit information for a {dim}D graph needs {d} values (diagonal) "
            f"or {d * (d + 1) // 2} (upper triangle), got {vals.size}")
    if information_problems(M[None]).size:
        raise ConfigError(f"outliers: explicit information {list(vals)} is not positive "
                          f"definite")
    return M


# ----------------------------------------------------------------------------- sampling
def _pairs_random(rng: np.random.Generator, m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ordered pairs uniform over ``{(i, j): 0 <= i, j < m, |i - j| >= 2}``, one per entry
    of ``m`` (``m >= 3``), by rejection in vectorized rounds."""
    i = np.zeros(m.shape[0], np.int64)
    j = np.zeros(m.shape[0], np.int64)
    todo = np.arange(m.shape[0])
    for _ in range(_MAX_PAIR_ROUNDS):
        if todo.size == 0:
            break
        mm = m[todo]
        ci, cj = rng.integers(0, mm), rng.integers(0, mm)
        ok = np.abs(ci - cj) >= 2
        i[todo[ok]], j[todo[ok]] = ci[ok], cj[ok]
        todo = todo[~ok]
    if todo.size:  # pragma: no cover - probability < 1e-21
        raise ConfigError("outliers: could not draw valid endpoint pairs")
    return i, j


def _pairs_local(rng: np.random.Generator, m: np.ndarray, window: int):
    """``i`` uniform over ``0 .. m-1`` among indices with a partner, ``j`` uniform over
    ``[i - window, i + window] ∩ [0, m-1]`` minus ``|i - j| < 2`` (exact, no rejection for
    ``j``), then each pair swapped by a fair coin."""
    k = m.shape[0]
    i = np.zeros(k, np.int64)
    todo = np.arange(k)
    for _ in range(_MAX_PAIR_ROUNDS):
        if todo.size == 0:
            break
        ci = rng.integers(0, m[todo])
        ok = _n_partners(ci, m[todo], window) > 0
        i[todo[ok]] = ci[ok]
        todo = todo[~ok]
    if todo.size:  # pragma: no cover - only middle index of m == 3 lacks a partner
        raise ConfigError("outliers: could not draw valid endpoint pairs")
    lo = np.maximum(0, i - window)
    hi = np.minimum(m - 1, i + window)
    n_left = np.maximum(0, i - 1 - lo)      # lo .. i-2
    n_right = np.maximum(0, hi - i - 1)     # i+2 .. hi
    u = rng.integers(0, n_left + n_right)
    j = np.where(u < n_left, lo + u, i + 2 + (u - n_left))
    swap = rng.random(k) < 0.5
    return np.where(swap, j, i), np.where(swap, i, j)


def _n_partners(i, m, window):
    lo = np.maximum(0, i - window)
    hi = np.minimum(m - 1, i + window)
    return np.maximum(0, i - 1 - lo) + np.maximum(0, hi - i - 1)


def _draw_measurements(rng, k: int, dim: int, spec: OutlierSpec, extent: np.ndarray):
    """``(k, 3)`` or ``(k, 7)`` relative poses per the spec's measurement model."""
    if spec.measurement == "identity":           # "the same place": no draw
        return lie.identity(dim, k)
    if spec.measurement == "uniform":
        t = rng.uniform(-extent, extent, size=(k, dim))
        if dim == 2:
            return np.column_stack([t, rng.uniform(-np.pi, np.pi, size=k)])
        q = lie.quat_normalize(rng.standard_normal((k, 4)))  # Haar on SO(3)
        return np.column_stack([t, q])
    sig_r = math.radians(spec.sigma_rot_deg)
    t = rng.normal(0.0, spec.sigma_trans, size=(k, dim))
    if dim == 2:
        return np.column_stack([t, lie.wrap_angle(rng.normal(0.0, sig_r, size=k))])
    w = rng.normal(0.0, sig_r, size=(k, 3))
    return np.column_stack([t, lie.quat_normalize(lie.so3_exp_quat(w))])


def _expand(start_i, start_j, sizes):
    """Edges ``(i + k, j + k)``, ``k < size``, of each group, in group order."""
    offs = np.arange(int(sizes.sum())) - np.repeat(np.cumsum(sizes) - sizes, sizes)
    return np.repeat(start_i, sizes) + offs, np.repeat(start_j, sizes) + offs


def _mahalanobis_sq(dim, ref, ei, ej, Z, Om):
    r = lie.log(dim, lie.between(dim, Z, lie.between(dim, ref[ei], ref[ej])))
    return np.einsum("ei,eij,ej->e", r, Om, r)


def _group_sizes(rng, spec: OutlierSpec, n_out: int) -> np.ndarray:
    """The groups' lengths, summing to ``n_out``: ``group_size`` each (1 outside the group
    models), or for ``group_sizes = "mixed"`` each 1 or ``group_size`` with equal odds
    (drawn first, so the fixed sizes draw nothing); the last truncated."""
    g = spec.group_size if spec.is_group else 1
    if spec.is_group and spec.group_sizes == "mixed" and g > 1:
        c = np.where(rng.random(n_out) < 0.5, 1, g).astype(np.int64)
        n_groups = int(np.searchsorted(np.cumsum(c), n_out)) + 1
        sizes = c[:n_groups]
        sizes[-1] -= int(sizes.sum()) - n_out
        return sizes
    n_groups = -(-n_out // g)
    sizes = np.full(n_groups, g, np.int64)
    sizes[-1] = n_out - (n_groups - 1) * g
    return sizes


def _acceptable(spec, dim, ref, ci, cj, cZ, cOm, csz, threshold) -> np.ndarray:
    """Which candidate groups (start ``(ci, cj)``, sizes ``csz``) the spec keeps:
    ``reject_consistent`` -- every edge with ``x² >= threshold`` (``chi2``) or the first
    edge with ``x >= threshold`` (``risam``: the norm against the quantile, as riSAM's
    g2o-2-irl); ``radius`` -- the first edge's endpoints within ``radius`` metres at the
    reference (riSAM's close outliers)."""
    ok = np.ones(ci.size, bool)
    if threshold is not None and spec.reject_test == "risam":
        ok &= _mahalanobis_sq(dim, ref, ci, cj, cZ, cOm) >= threshold ** 2
    elif threshold is not None:
        ei, ej = _expand(ci, cj, csz)
        x2 = _mahalanobis_sq(dim, ref, ei, ej, np.repeat(cZ, csz, axis=0),
                             np.repeat(cOm, csz, axis=0))
        ok &= np.minimum.reduceat(x2, np.cumsum(csz) - csz) >= threshold
    if spec.radius is not None:
        t = lie.translations(dim, ref)
        ok &= np.linalg.norm(t[cj] - t[ci], axis=1) <= spec.radius
    return ok


# ----------------------------------------------------------------------------- inject
def inject(graph: PoseGraph, spec: OutlierSpec,
           reference: np.ndarray | None = None, optimum=None) -> PoseGraph:
    """Append outlier loop closures to ``graph``.

    Parameters
    ----------
    graph : PoseGraph
        The original graph; it must not already hold labelled outliers (the ratio is
        defined relative to an outlier-free original).
    spec : OutlierSpec
        What to inject.
    reference : (n, 3) or (n, 7) array, optional
        Poses used for the translation extent of ``"uniform"`` and for
        ``reject_consistent``.  Defaults to ``graph.ground_truth`` if present, else
        ``graph.poses`` (the initial estimate, e.g. chained odometry); for
        ``spec.consistent_with == "clean-optimum"``, ``optimum(graph)``.
    optimum : callable, optional
        ``optimum(graph) -> poses``: the clean graph's least-squares optimum, for a spec
        whose ``consistent_with`` is ``clean-optimum`` (the graph layer has no solver; the run
        layer hands it :func:`rbench.run.reference.l2_optimum`).

    Returns
    -------
    PoseGraph
        A new graph: the original edges unchanged, then ``n_out`` edges with
        ``kind == EdgeKind.LOOP`` and ``is_outlier == True``.  ``meta["outliers"]`` is
        ``spec.to_dict()`` plus ``n_outliers``, ``n_original_loops`` (``L``) and
        ``reference`` (``"ground_truth"``, ``"initial"``, ``"clean-optimum"`` or ``"given"``).

    Raises
    ------
    ConfigError
        On a spec that does not fit the graph: explicit information of the wrong size or
        not positive definite (checked even when ``n_out == 0``); when ``n_out > 0``, a
        graph with fewer than 3 poses (or fewer than ``g + 2`` for runs of ``g``
        outliers), no edge to copy information from; a graph that already holds labelled
        outliers, a bad
        ``reference``, or ``reject_consistent`` failing to find enough inconsistent
        candidates in :data:`_MAX_REJECT_ROUNDS` rounds.
    """
    if not isinstance(spec, OutlierSpec):
        raise ConfigError(f"outliers: expected an OutlierSpec, got {type(spec).__name__}")
    dim, n, d = graph.dim, graph.n_poses, graph.tangent_dim
    if graph.n_outliers:
        raise ConfigError(f"outliers: graph {graph.name!r} already holds {graph.n_outliers} "
                          "labelled outliers; inject into the original graph")
    if reference is not None:
        ref_name = "given"
        ref = np.asarray(reference, dtype=float)
        if ref.shape != (n, lie.pose_size(dim)) or not np.all(np.isfinite(ref)):
            raise ConfigError(f"outliers: reference must be a finite array of shape "
                              f"{(n, lie.pose_size(dim))}, got shape {ref.shape}")
    elif spec.consistent_with == "clean-optimum":
        if optimum is None:
            raise ConfigError("outliers: consistent_with = 'clean-optimum' needs the clean graph's "
                              "optimum (inject's optimum=; rbench.api hands it)")
        ref_name, ref = "clean-optimum", np.asarray(optimum(graph), dtype=float)
    elif graph.ground_truth is not None:
        ref_name, ref = "ground_truth", graph.ground_truth
    else:
        ref_name, ref = "initial", graph.poses

    explicit = information_matrix(spec, dim)   # validates even when n_out == 0
    L = graph.n_loops
    n_out = n_outliers_for(spec, L)
    meta = {**graph.meta, "outliers": spec.to_dict() | {
        "n_outliers": n_out, "n_original_loops": L, "reference": ref_name}}
    p = lie.pose_size(dim)
    if n_out == 0:
        return graph.with_edges(np.zeros(0, np.int64), np.zeros(0, np.int64),
                                np.zeros((0, p)), np.zeros((0, d, d)),
                                np.zeros(0, np.int8), np.zeros(0, bool), meta=meta)

    if n < 3:
        raise ConfigError(f"outliers: graph {graph.name!r} has {n} poses; at least 3 are "
                          "needed to place a loop closure (|i - j| >= 2)")
    rng = np.random.default_rng(np.random.SeedSequence([spec.seed, _SALT]))
    sizes = _group_sizes(rng, spec, n_out)
    n_groups = sizes.size
    if n - int(sizes.max()) + 1 < 3:
        raise ConfigError(f"outliers: graph {graph.name!r} has {n} poses, too few for runs "
                          f"of {int(sizes.max())} outliers (needs at least "
                          f"{int(sizes.max()) + 2})")
    if explicit is None:
        src = graph.loop_mask & ~graph.is_outlier
        if not np.any(src):
            src = graph.odometry_mask
        if not np.any(src):
            raise ConfigError(f"outliers: graph {graph.name!r} has neither loop closures nor "
                              "odometry to copy information from; give explicit information")
        src_info = graph.information[src]
    extent = np.ptp(lie.translations(dim, ref), axis=0)
    threshold = float(chi2.ppf(spec.reject_prob, d)) if spec.reject_consistent else None
    filtering = spec.reject_consistent or spec.radius is not None
    start_i = np.zeros(n_groups, np.int64)
    start_j = np.zeros(n_groups, np.int64)
    Z = np.zeros((n_groups, p))
    Om = np.zeros((n_groups, d, d))
    missing = np.arange(n_groups)
    for rnd in range(_MAX_REJECT_ROUNDS if filtering else 1):
        factor = min(2 ** rnd, _MAX_REJECT_FACTOR)
        factor = max(1, min(factor, _MAX_CANDIDATES // missing.size))
        slot = np.tile(missing, factor)            # group slot each candidate would fill
        k = slot.size
        m = n - sizes[slot] + 1                    # valid start positions 0 .. m-1
        if spec.model in ("random", "group"):
            ci, cj = _pairs_random(rng, m)
        else:
            ci, cj = _pairs_local(rng, m, spec.window)
        cZ = _draw_measurements(rng, k, dim, spec, extent)
        if explicit is None:
            cOm = src_info[rng.integers(0, src_info.shape[0], size=k)]
        else:
            cOm = np.broadcast_to(explicit, (k, d, d))
        if not filtering:
            take = np.arange(k)
        else:
            ok = _acceptable(spec, dim, ref, ci, cj, cZ, cOm, sizes[slot], threshold)
            passing = np.flatnonzero(ok)
            _, first = np.unique(slot[passing], return_index=True)
            take = passing[first]                  # first passing candidate per slot
        s = slot[take]
        start_i[s], start_j[s], Z[s], Om[s] = ci[take], cj[take], cZ[take], cOm[take]
        missing = np.setdiff1d(missing, s, assume_unique=True)
        if missing.size == 0:
            break
    if missing.size:
        tests = [(n, w) for n, w, on in (
            ("reject_consistent", f"inconsistent with the reference (chi2 {spec.reject_prob} "
             f"quantile, d={d}, test {spec.reject_test})", spec.reject_consistent),
            ("radius", f"within {spec.radius} m", spec.radius is not None)) if on]
        what = " and ".join(w for _, w in tests)
        raise ConfigError(
            f"outliers: {' + '.join(n for n, _ in tests)} found only "
            f"{n_groups - missing.size} of {n_groups} candidate groups "
            f"{what} after {_MAX_REJECT_ROUNDS} rounds; the model asks for outliers this "
            "graph's reference cannot provide")

    ei, ej = _expand(start_i, start_j, sizes)
    return graph.with_edges(
        ei, ej, np.repeat(Z, sizes, axis=0), np.repeat(Om, sizes, axis=0),
        np.full(n_out, EdgeKind.LOOP, np.int8), np.ones(n_out, bool), meta=meta)

"""Accuracy and detection metrics as pure functions (evo's definitions, NumPy only).

* :func:`align` -- the rigid SE(d) transform (no scale) that best maps an estimate's
  positions onto the reference's: Umeyama, "Least-squares estimation of transformation
  parameters between two point patterns", TPAMI 1991, eqs. 38-42 with c = 1 (evo's
  ``align`` without ``correct_scale``).
* :func:`ate` -- absolute trajectory error after that alignment: translation RMSE (metres)
  and rotation RMSE (degrees, angle of ``R_ref^T R_est``), evo's APE for the translation
  and rotation-angle relations.
* :func:`rpe` -- relative pose error between consecutive poses (delta = 1 pose).
* :func:`detection` -- outlier detection with outliers as the positive class, from a
  method's final weights (an edge is declared an outlier when its weight < threshold).
"""
from __future__ import annotations

import dataclasses

import numpy as np

from rbench.numerics import lie


@dataclasses.dataclass(frozen=True)
class ATE:
    trans_rmse_m: float
    rot_rmse_deg: float
    trans_max_m: float


@dataclasses.dataclass(frozen=True)
class RPE:
    trans_rmse_m: float
    rot_rmse_deg: float


@dataclasses.dataclass(frozen=True)
class Detection:
    tp: int
    fp: int
    fn: int
    tn: int
    precision: float | None
    recall: float | None
    f1: float | None


def align(dim: int, est: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Pose ``A`` (vector form) minimizing ``sum |A * p_est - p_ref|^2`` over positions."""
    p, q = lie.translations(dim, est), lie.translations(dim, ref)
    mp, mq = p.mean(0), q.mean(0)
    S = (q - mq).T @ (p - mp) / p.shape[0]
    U, _, Vt = np.linalg.svd(S)
    D = np.eye(dim)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        D[-1, -1] = -1.0
    R = U @ D @ Vt
    T = np.eye(dim + 1)
    T[:dim, :dim] = R
    T[:dim, dim] = mq - R @ mp
    return lie.from_matrix(dim, T)


def _rotation_angle_deg(dim: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    rel = lie.between(dim, a, b)
    if dim == 2:
        return np.degrees(np.abs(lie.wrap_angle(rel[:, 2])))
    return np.degrees(np.linalg.norm(lie.so3_log_quat(rel[:, 3:]), axis=1))


def ate(dim: int, est: np.ndarray, ref: np.ndarray, aligned: bool = True) -> ATE:
    """Absolute trajectory error of ``est`` against ``ref`` (same pose order)."""
    if aligned:
        A = align(dim, est, ref)
        est = lie.compose(dim, np.broadcast_to(A, est.shape), est)
    dt = np.linalg.norm(lie.translations(dim, est) - lie.translations(dim, ref), axis=1)
    ang = _rotation_angle_deg(dim, ref, est)
    return ATE(float(np.sqrt(np.mean(dt ** 2))), float(np.sqrt(np.mean(ang ** 2))),
               float(dt.max(initial=0.0)))


def rpe(dim: int, est: np.ndarray, ref: np.ndarray, delta: int = 1) -> RPE:
    """Relative pose error over pose pairs ``(k, k + delta)``."""
    e = lie.between(dim, est[:-delta], est[delta:])
    r = lie.between(dim, ref[:-delta], ref[delta:])
    err = lie.between(dim, r, e)
    dt = np.linalg.norm(lie.translations(dim, err), axis=1)
    ang = _rotation_angle_deg(dim, r, e)
    return RPE(float(np.sqrt(np.mean(dt ** 2))), float(np.sqrt(np.mean(ang ** 2))))


def detection(is_outlier: np.ndarray, weights: np.ndarray, threshold: float = 0.5,
              mask: np.ndarray | None = None) -> Detection:
    """Outliers are the positive class; an edge is declared an outlier when its weight is
    below ``threshold``.  ``mask`` restricts the count (e.g. to loop closures).  A ratio
    that is 0/0 is undefined and returned as None, never 0 or 1: precision when nothing
    was declared an outlier, recall when there was nothing to find, F1
    (= 2tp / (2tp + fp + fn)) when both."""
    truth = np.asarray(is_outlier, bool)
    said = np.asarray(weights, float) < threshold
    if mask is not None:
        truth, said = truth[mask], said[mask]
    tp = int(np.count_nonzero(said & truth))
    fp = int(np.count_nonzero(said & ~truth))
    fn = int(np.count_nonzero(~said & truth))
    tn = int(np.count_nonzero(~said & ~truth))
    precision = tp / (tp + fp) if tp + fp else None
    recall = tp / (tp + fn) if tp + fn else None
    f1 = 2 * tp / (2 * tp + fp + fn) if tp + fp + fn else None
    return Detection(tp, fp, fn, tn, precision, recall, f1)

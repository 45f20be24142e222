r"""Switchable constraints (Sünderhauf & Protzel, IROS 2012) in GTSAM: one switch variable
per robustified edge, solved jointly with the poses by GTSAM's LM (or GN).

GTSAM's Python wheel has neither Vertigo's ``BetweenFactorSwitchableLinear`` nor its switch
value types, nor an expression for "scalar times a between factor's error", so each
switchable edge is a ``gtsam.CustomFactor`` on ``(X_i, X_j, s_e)`` whose Python callback
wraps the edge's own ``BetweenFactorPose2/3`` (C++):

* error ``Ψ(s) L r`` (``L r`` = the between factor's whitened error, noise model Unit), so
  the factor's error is ``½ Ψ(s)² x²``;
* Jacobians ``Ψ(s) A_i``, ``Ψ(s) A_j`` (``A`` = the between factor's whitened Jacobians,
  one C++ ``linearize``) and ``Ψ′(s) L r``;
* the switch: a ``double`` under ``gtsam.symbol('s', k)``, with ``PriorFactorDouble(γ,
  σ = √Ξ)`` -- the paper's ``½ (γ − s)²/Ξ``.

Ψ, γ, Ξ and s₀ are :mod:`rbench.robust.switchable`'s (the method's, the file's or Vertigo's).

Clipping.  Vertigo's GTSAM switch (``SwitchVariableLinear::retract``) clips the switch to
[0, 1] in its retraction; rbench's NumPy engine and Ceres helper do the same (projection,
bounds).  A Python ``double`` in GTSAM retracts by plain addition and a new value type
cannot be defined from Python, so here the *factor* clips: it uses ``Ψ(clip(s))`` with the
clipped function's derivative (0 outside the domain), and the reported weights are
``Ψ(clip(s))``.  Inside the domain the cost is the same function; outside it the prior alone
acts on s and pulls it back (the linear switch's optimum ``1/(1 + Ξ x²)`` lies in (0, 1]),
so the minima are the same and only the path differs where an LM step leaves [0, 1].

Only the linear switch (``sc``).  ``sc-sigmoid`` is not offered: its switch starts at
s₀ = γ = 10, where Ψ′ = 4.5e-5, so the first LM steps move an outlier's switch by
thousands (Ψ′² x² is tiny in its Hessian); Vertigo's ``SwitchVariableSigmoid`` and rbench's
other back-ends clip it back to [−10, 10], a GTSAM ``double`` cannot, and clipping inside
the factor leaves the prior alone to pull it back, in one step, to 10.  Measured against
the NumPy engine on the test graphs (a 300-pose Manhattan world, a 96-pose sphere, Vertigo's
ring, 30 % outliers): costs 59 % to 3000× higher, with either choice.

Cost: every call of the callback is one Python call per switchable edge per linearization
(and per error evaluation); BENCHMARKS.md "Switchable constraints and max-mixture" measures
what that costs against the adapter's plain L2 on the same graph.
"""
from __future__ import annotations

import gtsam
import numpy as np

from rbench.solve.interface import SolveOptions, SolveResult
from rbench.graph.model import PoseGraph
from rbench.robust.switchable import SwitchFunction, SwitchParams

from . import graph as G
from .solve import initial_poses, iteration_log, optimize

__all__ = ["build", "solve_switchable", "switch_key", "switchable_factor"]


def switch_key(k: int) -> int:
    """The GTSAM key of the k-th switch."""
    return gtsam.symbol("s", k)


def _psi(fn: SwitchFunction, s: float) -> tuple[float, float]:
    """``Ψ(clip(s))`` and its derivative in s (0 outside the domain)."""
    inside = fn.lower <= s <= fn.upper
    c = min(max(s, fn.lower), fn.upper)
    psi, dpsi = fn(np.array([c]))
    return float(psi[0]), float(dpsi[0]) if inside else 0.0


def switchable_factor(between, key_s: int, fn: SwitchFunction) -> "gtsam.CustomFactor":
    """``CustomFactor`` on ``between``'s two poses and the switch ``key_s`` (module doc)."""
    keys = list(between.keys()) + [key_s]
    d = between.dim()

    def error(this, values, H):
        psi, dpsi = _psi(fn, values.atDouble(key_s))
        if H is None:
            return psi * between.whitenedError(values)
        A, b = between.linearize(values).jacobian()       # b = −L r
        H[0] = psi * A[:, :d]
        H[1] = psi * A[:, d:]
        H[2] = (-dpsi * b).reshape(d, 1)
        return -psi * b

    return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(d), keys, error)


def build(graph: PoseGraph, sw: SwitchParams, poses: np.ndarray):
    """The factor graph (pose graph with the switchable edges replaced, switch priors
    appended), its initial values and :func:`graph.build`'s slot bookkeeping."""
    fg, values, info = G.build(graph, poses=poses)
    for k, (e, s0, gamma, inf) in enumerate(zip(sw.edges, sw.initial, sw.prior,
                                                 sw.information)):
        key = switch_key(k)
        values.insert(key, float(s0))
        slot = int(info["edge_slots"][e])
        fg.replace(slot, switchable_factor(fg.at(slot), key, sw.function))
        fg.add(gtsam.PriorFactorDouble(key, float(gamma),
                                       gtsam.noiseModel.Isotropic.Sigma(1, float(inf) ** -0.5)))
    return fg, values, info


def solve_switchable(graph: PoseGraph, sw: SwitchParams,
                     options: SolveOptions | None = None, on_step=None) -> SolveResult:
    """Switchable constraints with GTSAM's LM / GN (module doc).  ``weights`` are
    ``Ψ(clip(s))`` on the switchable edges, 1 elsewhere; ``cost`` is the factor graph's
    error (switch priors included; the gauge prior is ~0); ``on_step``: told each
    iteration (:func:`.solve.optimize`)."""
    options = options or SolveOptions()
    P0 = initial_poses(graph, options)
    fg, values, info = build(graph, sw, P0)
    run = optimize(fg, values, options, on_step)
    cost = float(fg.error(run.result))
    poses = G.poses_from_values(run.result, graph.dim, graph.n_poses)
    s = np.array([run.result.atDouble(switch_key(k)) for k in range(sw.edges.size)])
    w = np.ones(graph.n_edges)
    w[sw.edges] = [_psi(sw.function, v)[0] for v in s]
    status, msg = run.outcome(options, cost)
    extra = run.extra(graph, fg, info, poses, cost)
    extra.update(switches=int(sw.edges.size),
                 library_call="gtsam.CustomFactor(Psi(s) * BetweenFactor whitened error) + "
                              "PriorFactorDouble(gamma, sqrt(xi))")
    return SolveResult(poses=poses, status=status, iterations=int(run.opt.iterations()),
                       solver_time_s=run.solver_time, cost=cost, weights=w, message=msg,
                       log=iteration_log(run.rec, graph.n_edges, True, run.lambda0),
                       extra=extra)



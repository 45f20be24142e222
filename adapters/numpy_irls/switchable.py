r"""Switchable constraints (Sünderhauf & Protzel, IROS 2012) in the NumPy engine: one switch
variable per robustified edge, solved jointly with the poses by the engine's GN/LM.

Whitened residuals: ``Ψ(s_e) L_e r_e`` per switchable edge (``L_eᵀ L_e = Ω_e``) and
``√I_e (γ_e − s_e)`` per switch prior (``I_e = 1/Ξ_e``); see :mod:`rbench.robust.switchable` for
Ψ, γ, Ξ and their defaults.  With ``c = Ψ Ψ′``, ``u = Ω r`` and ``x² = rᵀ Ω r`` the
Gauss-Newton system over poses x and switches s is::

    H_xx = Σ Ψ² Jᵀ Ω J        H_xs,e = c Jᵀ u        H_ss,e = h = Ψ′² x² + I   (diagonal)
    g_x  = Σ Ψ² Jᵀ u          g_s,e  = c x² − I (γ − s)

The switch block is diagonal and each switch couples only its own edge's two poses, so
rbench eliminates the switches (Schur complement): ``H_red = H_xx − Σ b bᵀ / h`` with
``b = c Jᵀ u`` is, per edge, ``Jᵀ (c²/h) u uᵀ J`` -- the same sparsity as the pose graph,
filled by the engine's one-``bincount`` assembly into the pattern it already has; then
``ds = −(g_s + c uᵀ (J_i dx_i + J_j dx_j)) / h``.  LM's Marquardt damping of the whole
system, ``H + λ diag(H)``, damps the switch block to ``h (1 + λ)``, so the correction
scales by ``1/(1 + λ)`` and a damping retry only re-combines two assembled arrays.  (The
alternative, handing CHOLMOD the larger system with the switches appended, is measured in
BENCHMARKS.md "Switchable constraints and max-mixture".)

After every step the switches are clipped to the switch function's domain, as Vertigo's
``VertexSwitchLinear::oplus`` does ([0, 1] for the linear Ψ); LM's gain ratio uses the
unclipped step's predicted decrease (as g2o does with Vertigo's vertex).
"""
from __future__ import annotations

import dataclasses

import numpy as np

from rbench.robust.switchable import SwitchParams

from .normal_equations import Pattern, assemble


@dataclasses.dataclass
class Linearized:
    """The switch block at one linearization: the Schur correction (``data1`` in the
    pattern's ``H.data`` layout and ``g1``, both for an undamped switch block) and what
    the back-substitution and the gain ratio need."""

    data1: np.ndarray
    g1: np.ndarray
    h: np.ndarray
    gs: np.ndarray
    c: np.ndarray
    u: np.ndarray


@dataclasses.dataclass
class Switches:
    """The switches of one solve (``params.edges`` are the switchable edges)."""

    params: SwitchParams
    edge_i: np.ndarray
    edge_j: np.ndarray

    @property
    def initial(self) -> np.ndarray:
        return self.params.initial.copy()

    def clip(self, s: np.ndarray) -> np.ndarray:
        fn = self.params.function
        return np.clip(s, fn.lower, fn.upper)

    def weights(self, s: np.ndarray, n_edges: int) -> np.ndarray:
        """Ψ(s) on the switchable edges, 1 elsewhere: the method's weights."""
        w = np.ones(n_edges)
        w[self.params.edges] = self.params.function(s)[0]
        return w

    def weigh(self, x2: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per-edge cost (GTSAM's ½ convention, each switch prior added to its edge) and
        the pose block's weight Ψ²."""
        p = self.params
        psi = p.function(s)[0]
        w = np.ones_like(x2)
        w[p.edges] = psi * psi
        terms = 0.5 * w * x2
        terms[p.edges] += 0.5 * p.information * (p.prior - s) ** 2
        return terms, w

    def linearize(self, pat: Pattern, r, x2, s, Ji, Jj, information) -> Linearized:
        p = self.params
        e = p.edges
        psi, dpsi = p.function(s)
        c = psi * dpsi
        u = np.einsum("kab,kb->ka", information[e], r[e])
        h = dpsi * dpsi * x2[e] + p.information
        gs = c * x2[e] - p.information * (p.prior - s)
        # the correction of the switchable edges in the pattern (Ψ > 0)
        pos = np.searchsorted(pat.edges, e)
        inp = (pos < pat.edges.size) & (pat.edges[np.minimum(pos, pat.edges.size - 1)] == e)
        sub = dataclasses.replace(pat, slots=pat.slots[pos[inp]], edges=e[inp],
                                  var_i=pat.var_i[pos[inp]], var_j=pat.var_j[pos[inp]])
        ui, ci, hi = u[inp], c[inp], h[inp]
        W1 = ((ci * ci / hi)[:, None, None] * ui[:, :, None]) * ui[:, None, :]
        Wr1 = (ci * gs[inp] / hi)[:, None] * ui
        H1, g1 = assemble(sub, None, Ji[e[inp]], Jj[e[inp]], W1, Wr=Wr1)
        return Linearized(H1.data, g1, h, gs, c, u)

    def back_substitute(self, lin: Linearized, delta: np.ndarray, Ji, Jj,
                        scale: float) -> np.ndarray:
        """``ds`` for the pose step ``delta`` (per vertex, zero on fixed ones); ``scale`` is
        ``1/(1 + λ)``."""
        e = self.params.edges
        v = np.einsum("kab,kb->ka", Ji[e], delta[self.edge_i[e]]) \
            + np.einsum("kab,kb->ka", Jj[e], delta[self.edge_j[e]])
        return -(lin.gs + lin.c * np.einsum("ka,ka->k", lin.u, v)) * (scale / lin.h)

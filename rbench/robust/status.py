"""How a solve ends and what it logs on the way: the two types every solving layer shares.

The outer loops (:mod:`rbench.robust.gnc`, :mod:`rbench.robust.adaptive`), the adapter interface
(:mod:`rbench.solve.interface`, which hands both on to the back-ends) and the back-ends use them,
so they live below all of those and import nothing of rbench.
"""
from __future__ import annotations

import dataclasses
import enum


class Status(str, enum.Enum):
    """How a solve ended.  Values are what users type and what the result store holds."""

    CONVERGED = "converged"
    MAX_ITERATIONS = "max-iterations"
    DIVERGED = "diverged"
    FAILED = "failed"
    TIMEOUT = "timeout"


@dataclasses.dataclass(frozen=True)
class IterationRecord:
    """One line of a solver's iteration log."""

    iteration: int
    cost: float              # robust cost, GTSAM's 1/2 convention: sum 1/2 rho(x^2)
    step_norm: float         # infinity norm of the accepted step (m, rad); 0 if rejected
    damping: float           # LM lambda (0 for GN)
    active_edges: int        # edges with non-zero weight in the normal equations
    weight_min: float
    weight_mean: float
    time_s: float            # wall time since the solve started

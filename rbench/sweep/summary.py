"""The summary of a sweep: what it counted (done, failed, skipped, ...), its times, the store
keys of its runs and the failures' messages.  Its own module because the runner fills it,
progress reporters read it and ``rbench sweep`` prints it and picks its exit status by it."""
from __future__ import annotations

import dataclasses


@dataclasses.dataclass
class Summary:
    """The counts and times of a sweep (:func:`rbench.sweep.runner.run_sweep`)."""

    total: int = 0
    skipped: int = 0
    done: int = 0
    failed: int = 0
    unsupported: int = 0
    by_other: int = 0           # of the skipped: runs a concurrent sweep did meanwhile
    wall_s: float = 0.0
    solver_s: float = 0.0
    keys: list = dataclasses.field(default_factory=list, repr=False)
    failures: list = dataclasses.field(default_factory=list, repr=False)
    """``(status, "method on adapter, dataset: message")`` of each failed run, in order."""

    @property
    def remaining(self) -> int:
        return self.total - self.skipped - self.done - self.failed - self.unsupported

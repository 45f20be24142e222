"""The base class rbench's back-ends share: ``supports`` and ``solve`` through the one
solve driver (:mod:`rbench.solve.driver`), so an adapter writes only ``name``,
``available``, ``capabilities`` and ``problem``."""
from __future__ import annotations

from rbench.solve import driver
from rbench.solve.interface import SolveOptions, SolveResult


class Backend:
    """Mix-in for an :class:`~rbench.solve.interface.Adapter`."""

    def supports(self, method, options: SolveOptions | None = None) -> bool | str:
        """True, or why this back-end cannot run ``method`` (with ``options``, when given;
        :func:`driver.refusal`)."""
        why = driver.refusal(self, method, options)
        return True if why is None else why

    def solve(self, graph, method, options: SolveOptions | None = None) -> SolveResult:
        """:func:`driver.solve` on this back-end."""
        return driver.solve(self, graph, method, options or SolveOptions())


class BaseProblem:
    """Defaults for a back-end's :class:`~rbench.solve.interface.Problem`: a context
    manager with nothing to release (override ``__exit__`` to close a library's resources),
    no ``extra``.  A subclass defines ``x2``, ``inner``, ``native`` and ``solver_time_s``
    as its library offers them."""

    extra: dict = {}

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

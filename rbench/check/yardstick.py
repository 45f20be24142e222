"""The check's time yardstick: a fixed piece of work that no change to rbench can speed up
or slow down, timed throughout the same check as the runs.

A run's solver time is divided by it, so a ratio tracks the run, not the machine's speed
or load.  (The ratio to an rbench run, such as the NumPy L2 solve, cannot see a uniform
slowdown of the engine that run uses: both slow down together.)  The work is one sparse LU
factorization (SciPy's SuperLU, COLAMD ordering) of a fixed 22 500 x 22 500 matrix, a
shifted 2D grid Laplacian: sparse factorization is what every back-end's solve spends its
time on, it is single-threaded (one BLAS thread, as the check's runs), and it takes about
0.08 s on this project's 2-core machines when they are quiet.  A machine's load moves
within minutes, so the yardstick is timed ``repeats`` times before the sweeps and after
them and, by a :class:`Sampler` thread, about once a second *while* they run (seeing the
same contention as the runs); :class:`Yardstick` keeps every timing and uses their median.
"""
from __future__ import annotations

import dataclasses
import statistics
import threading
import time
from functools import lru_cache

GRID = 150
"""Side of the grid whose Laplacian is factorized (GRID² unknowns)."""


@lru_cache(maxsize=1)
def _matrix():
    import scipy.sparse as sp

    t = sp.diags([-1.0, 2.001, -1.0], [-1, 0, 1], shape=(GRID, GRID))
    eye = sp.identity(GRID)
    return (sp.kron(t, eye) + sp.kron(eye, t)).tocsc()


def timings(repeats: int = 5) -> list[float]:
    """Seconds of each of ``repeats`` factorizations, one BLAS thread."""
    from scipy.sparse.linalg import splu
    from threadpoolctl import threadpool_limits

    a = _matrix()
    out = []
    with threadpool_limits(limits=1):
        for _ in range(max(1, repeats)):
            t0 = time.perf_counter()
            splu(a, permc_spec="COLAMD")
            out.append(time.perf_counter() - t0)
    return out


class Sampler:
    """A thread that times one factorization every ``every_s`` seconds while the check's
    sweeps run (``with Sampler() as s: ...``; ``s.timings`` afterwards).  About 8 % of
    one core: the runs keep their machine."""

    def __init__(self, every_s: float = 1.0):
        self.every_s, self.timings = every_s, []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="rbench-yardstick",
                                        daemon=True)

    def _loop(self) -> None:
        while not self._stop.wait(self.every_s):
            self.timings.extend(timings(1))

    def __enter__(self) -> "Sampler":
        _matrix()
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()


@dataclasses.dataclass(frozen=True)
class Yardstick:
    """Every timing of one check (seconds each); :attr:`seconds` is their median."""

    timings: tuple

    @property
    def seconds(self) -> float:
        return statistics.median(self.timings)

    @property
    def spread(self) -> float:
        """Slowest over fastest timing: how much the machine's speed moved during the
        check."""
        return max(self.timings) / min(self.timings)

    def to_json(self) -> dict:
        """Its summary for the baseline (every timing would be hundreds of numbers)."""
        r = lambda t: float(f"{t:.4g}")  # noqa: E731
        return {"seconds": r(self.seconds), "timings": len(self.timings),
                "fastest": r(min(self.timings)), "slowest": r(max(self.timings)),
                "work": f"scipy splu, {GRID}x{GRID} grid Laplacian"}

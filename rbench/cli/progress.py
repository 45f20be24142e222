"""Progress of one ``rbench run`` on stderr (issue 23: no silent 48-second runs).

:class:`StageProgress` is the ``progress`` callback :func:`rbench.api.run` calls with each
step as it starts.  On a terminal it keeps one live line -- the step and its elapsed time,
redrawn twice a second, erased at the end; off a terminal it prints a plain line once a
step has lasted :data:`QUIET_S` seconds and then every :data:`EVERY_S` seconds, so that
quick runs print nothing extra and logs of slow ones show what is happening.  Within the
solve, :meth:`StageProgress.detail` is told where an outer loop stands (GNC's and the
adaptive kernels': outer iteration, inner iterations, loop closures kept, cost), shown after
the step.  Always on
stderr (``--json`` keeps stdout the record); ``--quiet`` turns it off.
"""
from __future__ import annotations

import sys
import threading
import time

#: off a terminal, a step is reported once it has lasted this long ...
QUIET_S = 2.0
#: ... and then again this often
EVERY_S = 10.0
TICK_S = 0.5


class StageProgress:
    """A context manager and the ``progress(stage)`` callback (module doc)."""

    def __init__(self, enabled: bool = True, stream=None):
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.tty = enabled and hasattr(self.stream, "isatty") and self.stream.isatty()
        self.stage, self.since, self.t0, self.printed = None, 0.0, time.perf_counter(), 0.0
        self.text = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = None

    def __call__(self, stage: str) -> None:
        with self._lock:
            self.stage, self.since, self.printed = stage, time.perf_counter(), 0.0
            self.text = None
        self._draw()

    def detail(self, text: str) -> None:
        """Where the current step stands (replaces the last detail; a new step clears it).
        Drawn at the next tick, so a loop of fast inner solves costs no output."""
        with self._lock:
            self.text = text

    def __enter__(self):
        if self.enabled:
            self._thread = threading.Thread(target=self._tick, daemon=True)
            self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        if self.tty:
            self.stream.write("\r\033[K")
            self.stream.flush()
        return False

    def _tick(self) -> None:
        while not self._stop.wait(TICK_S):
            self._draw()

    def _draw(self) -> None:
        if not self.enabled:
            return
        with self._lock:
            stage, now = self.stage, time.perf_counter()
            if stage is None:
                return
            step, total = now - self.since, now - self.t0
            what = stage if self.text is None else f"{stage}: {self.text}"
            if self.tty:
                line = f"\r\033[K{what} ({step:.0f} s; {total:.0f} s in all)"
            elif step >= QUIET_S and (not self.printed or now - self.printed >= EVERY_S):
                self.printed = now
                line = f"rbench: {what} ({step:.0f} s so far; {total:.0f} s in all)\n"
            else:
                return
            self.stream.write(line)
            self.stream.flush()

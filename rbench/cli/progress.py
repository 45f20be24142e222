"""Progress of one ``rbench run`` on stderr (issue 23: no silent 48-second runs).

:class:`StageProgress` is the ``progress`` callback :func:`rbench.api.run` calls with each
step as it starts.  On a terminal it keeps one live line through tqdm (the sweep's bar
library): the step, its detail, its elapsed time and the run's, cut to the terminal's
width and erased at the end; off a terminal it prints a plain line once a step has lasted
:data:`QUIET_S` seconds and then every :data:`EVERY_S` seconds, so that quick runs print
nothing extra and logs of slow ones show what is happening.  Within the solve,
:meth:`StageProgress.detail` is told where it stands (each iteration of a native solve,
each inner iteration and outer iteration of an outer loop; :mod:`rbench.solve.driver`),
shown after the step.  A clock thread wakes every :data:`TICK_S` seconds to keep the
elapsed times moving and to print the plain lines (tqdm's own monitor thread only resets
``miniters`` of stalled bars, every 10 s; it does not redraw a bar that nothing updates).
Always on stderr (``--json`` keeps stdout the record); ``--quiet`` turns it off.
"""
from __future__ import annotations

import os
import sys
import threading
import time

#: off a terminal, a step is reported once it has lasted this long ...
QUIET_S = 2.0
#: ... and then again this often
EVERY_S = 10.0
TICK_S = 0.5
#: the live line: the step (and its detail), its elapsed time, the run's (the postfix)
BAR_FORMAT = "{desc} ({elapsed}{postfix})"
#: on a terminal, detail updates redraw the line at most this often (tqdm's throttle)
REDRAW_S = 0.1


class StageProgress:
    """A context manager and the ``progress(stage)`` callback (module doc)."""

    def __init__(self, enabled: bool = True, stream=None):
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.tty = enabled and hasattr(self.stream, "isatty") and self.stream.isatty()
        self.stage, self.since, self.t0, self.printed = None, 0.0, time.perf_counter(), 0.0
        self.text = None
        self.bar = None                # the tqdm live line (a terminal only)
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = None

    def __call__(self, stage: str) -> None:
        with self._lock:
            self.stage, self.since, self.printed = stage, time.perf_counter(), 0.0
            self.text = None
        if self.bar is not None:
            self.bar.set_description_str(stage, refresh=False)
            self._total()
            self.bar.reset()           # the step's elapsed time starts again; redrawn
        else:
            self._plain()

    def detail(self, text: str) -> None:
        """Where the current step stands (replaces the last detail; a new step clears it).
        On a terminal the line is redrawn at most every :data:`REDRAW_S` s (tqdm's
        ``mininterval``); off one a plain line is printed if one is due, so a loop of fast
        iterations costs no output."""
        with self._lock:
            self.text = text
        if self.bar is not None:
            self.bar.set_description_str(self._what(), refresh=False)
            self.bar.update(0)         # a redraw, if the last is REDRAW_S old
        else:
            self._plain()

    def __enter__(self):
        if self.tty:
            from tqdm import tqdm

            sized = _columns(self.stream) > 0
            self.bar = tqdm(total=None, file=self.stream, bar_format=BAR_FORMAT, leave=False,
                            dynamic_ncols=sized, ncols=None if sized else 0,
                            nrows=None if sized else 0,
                            mininterval=REDRAW_S, miniters=0, desc=self.stage or "rbench")
        if self.enabled:
            self._thread = threading.Thread(target=self._tick, daemon=True)
            self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        if self.bar is not None:
            self.bar.close()           # leave=False: the line is erased
        return False

    def _tick(self) -> None:
        while not self._stop.wait(TICK_S):
            self._draw()

    def _total(self) -> None:
        """The live line's postfix: the run's elapsed time."""
        total = time.perf_counter() - self.t0
        self.bar.set_postfix_str(f"{self.bar.format_interval(total)} in all", refresh=False)

    def _what(self) -> str:
        """The step and its detail."""
        return self.stage if self.text is None else f"{self.stage}: {self.text}"

    def _draw(self) -> None:
        """A clock tick: the live line's elapsed times redrawn, or off a terminal a plain
        line when one is due."""
        if self.bar is None:
            self._plain()
        elif self.stage is not None:
            with self._lock:
                self._total()
                self.bar.refresh()

    def _plain(self) -> None:
        """Off a terminal: the plain line, when one is due (module doc)."""
        if not self.enabled:
            return
        with self._lock:
            stage, now = self.stage, time.perf_counter()
            if stage is None:
                return
            step, total = now - self.since, now - self.t0
            if step < QUIET_S or (self.printed and now - self.printed < EVERY_S):
                return
            self.printed = now
            self.stream.write(f"rbench: {self._what()} ({step:.0f} s so far; "
                              f"{total:.0f} s in all)\n")
            self.stream.flush()


def _columns(stream) -> int:
    """The terminal's width (0: unknown, e.g. a pseudo-terminal nobody sized, where tqdm
    would cut every line to nothing and draw no line in row 0: it is then neither cut
    nor held to a height)."""
    try:
        return os.get_terminal_size(stream.fileno()).columns
    except (AttributeError, OSError, ValueError):
        return 0

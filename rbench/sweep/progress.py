"""Progress of a sweep on a stream that is not a terminal: one plain line now and then.
A reporter is any ``report(summary, current)``; :func:`rbench.sweep.runner.run_sweep` calls
it after each event (``rbench sweep`` draws a tqdm bar instead on a terminal)."""
from __future__ import annotations

import sys
import time

from rbench.sweep.summary import Summary


def plain_progress(stream=sys.stderr, every_s: float = 10.0):
    """Periodic one-line progress for a stream that is not a terminal."""
    last = [0.0]

    def report(s: Summary, current: str) -> None:
        now = time.monotonic()
        if now - last[0] >= every_s or s.remaining == 0:
            last[0] = now
            print(f"sweep: {s.done} done, {s.failed} failed, {s.skipped} skipped, "
                  f"{s.remaining} remaining ({s.wall_s:.0f} s) | {current}", file=stream,
                  flush=True)
    return report

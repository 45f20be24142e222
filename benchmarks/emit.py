"""How a benchmark script ends, the same way for every script: its tables under one line
that names the command that made them, the wall time and the machine's load at the start
and the end (BENCHMARKS.md quotes these files; the load says how far to trust a time)."""
from __future__ import annotations

import os
import sys
import time
from pathlib import Path


def finish(script: str, argv, t0: float, load0: float, conditions: str, body: list[str],
           output: Path | None) -> int:
    """Print (and write to ``output``) the header line for ``script`` run with ``argv``
    (None: ``sys.argv``) since ``t0`` with 1-minute load ``load0`` then, ``conditions``
    (what holds for every row), then ``body``'s lines; returns exit status 0."""
    cmd = f"python benchmarks/{script} " + " ".join(argv if argv is not None else sys.argv[1:])
    text = "\n".join([
        f"`{cmd.strip()}` ({time.perf_counter() - t0:.0f} s; 1-minute load average "
        f"{load0:.1f} at the start, {os.getloadavg()[0]:.1f} at the end, 2 cores; "
        f"{conditions})", "", *body, ""])
    if output:
        Path(output).write_text(text, encoding="utf-8")
    print(text)
    return 0

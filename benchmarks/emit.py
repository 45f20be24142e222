"""How a benchmark script ends, the same way for every script: its tables under one line
that names the command that made them, the date, the wall time and the machine's load at
the start and the end (the load says how far to trust a time).  Each script writes only its
own ``benchmarks/<name>.md``; ``make bench-docs`` (benchmarks/assemble.py) includes those
files into BENCHMARKS.md between the hand-written readings of benchmarks/READINGS.md, so a
script never writes either of those two files (:func:`write` refuses)."""
from __future__ import annotations

import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: the hand-written readings and the page assembled from them: no script writes these
PROTECTED = (ROOT / "BENCHMARKS.md", ROOT / "benchmarks" / "READINGS.md")


def header(script: str, argv, t0: float, load0: float, conditions: str) -> str:
    """The line above a script's tables: ``script`` run with ``argv`` (None: ``sys.argv``),
    today's date, the seconds since ``t0``, the 1-minute load ``load0`` then and now,
    ``conditions`` (what holds for every row)."""
    cmd = f"python benchmarks/{script} " + " ".join(argv if argv is not None else sys.argv[1:])
    return (f"`{cmd.strip()}` ({time.strftime('%Y-%m-%d')}; {time.perf_counter() - t0:.0f} s; "
            f"1-minute load average {load0:.1f} at the start, {os.getloadavg()[0]:.1f} at the "
            f"end, {os.cpu_count()} cores; {conditions})")


def write(output, text: str) -> None:
    """Write ``text`` to ``output``, which must not be BENCHMARKS.md or the readings
    (they are hand-written or assembled; a table belongs in its own benchmarks/<name>.md)."""
    path = Path(output).resolve()
    if path in PROTECTED:
        raise SystemExit(f"error: {output}: a benchmark writes its own benchmarks/<name>.md, "
                         "not BENCHMARKS.md or benchmarks/READINGS.md (make bench-docs "
                         "assembles those)")
    path.write_text(text, encoding="utf-8")


def finish(script: str, argv, t0: float, load0: float, conditions: str, body: list[str],
           output: Path | None) -> int:
    """Print (and write to ``output``) :func:`header`'s line, then ``body``'s lines;
    returns exit status 0."""
    text = "\n".join([header(script, argv, t0, load0, conditions), "", *body, ""])
    if output:
        write(output, text)
    print(text)
    return 0

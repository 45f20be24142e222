"""How long the ``rbench`` command takes to answer when it does no work (issue 23: a slow
CLI): ``--version``, ``--help``, ``run --help`` and argument errors, timed as whole
processes (interpreter start-up to exit) for two source trees side by side -- BEFORE, a
git revision exported to a temporary folder, and AFTER, this working tree.  Runs
alternate (before, after, before, ...) so that a drift of the machine's speed hits both;
the table gives each one's minimum and median wall time and the ratio of the medians.

``--set run`` times whole ``rbench run`` processes instead (issue 25: per-run overhead):
a NumPy run's imports, its record's environment and the run itself.

Usage: ``python benchmarks/cli_startup_bench.py [--before REV] [--runs N] [--set
startup|run] [-o benchmarks/cli_startup.md]``.  Each process is what the console script runs,
``from rbench.cli import main; main()``, under this interpreter with ``PYTHONPATH`` set
to the tree, its output thrown away.  The exit status of each command must be the same
for both trees (a difference is printed in the table).
"""
from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from emit import finish

ROOT = Path(__file__).resolve().parents[1]
#: (what the row says, the arguments of ``rbench``)
COMMANDS = (("rbench --version", ["--version"]),
            ("rbench --help", ["--help"]),
            ("rbench run --help", ["run", "--help"]),
            ("argument error: rbench run --no-such-flag", ["run", "--no-such-flag"]),
            ("argument error: rbench inject --model nonsense",
             ["inject", "--model", "nonsense"]))
#: whole runs on the embedded default dataset (manhattan2d-1k), NumPy engine
RUNS = (("rbench run --method l2 -q", ["run", "--method", "l2", "-q"]),
        ("rbench run --method robust-start --outliers 0.5 -q",
         ["run", "--method", "robust-start", "--outliers", "0.5", "-q"]))
SETS = {"startup": COMMANDS, "run": RUNS}
MAIN = "import sys; from rbench.cli import main; sys.exit(main(prog_name='rbench'))"


def export(rev: str, folder: Path) -> str:
    """Write the ``rbench`` and ``adapters`` packages and the dataset registry of git
    revision ``rev`` into ``folder``; its short commit id."""
    sha = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", rev], check=True,
                         capture_output=True, text=True).stdout.strip()
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", sha, "rbench", "adapters",
                              "datasets"], check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(folder)], input=archive, check=True)
    return sha


def once(tree: Path, args: list[str]) -> tuple[float, int]:
    """One whole-process run of ``rbench ARGS`` from ``tree``: (wall seconds, exit status)."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    t = time.perf_counter()
    r = subprocess.run([sys.executable, "-c", MAIN, *args], env=env, cwd=tree,
                       stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                       stderr=subprocess.DEVNULL)
    return time.perf_counter() - t, r.returncode


def paired(trees: dict[str, Path], args: list[str], runs: int) -> dict[str, tuple]:
    """``{tree name: (wall times, exit statuses)}`` of ``runs`` alternating runs of each
    tree after one warm-up run each (not counted: it fills the file cache)."""
    for tree in trees.values():
        once(tree, args)
    times = {name: [] for name in trees}
    codes = {name: set() for name in trees}
    for _ in range(runs):
        for name, tree in trees.items():
            t, code = once(tree, args)
            times[name].append(t)
            codes[name].add(code)
    return {name: (times[name], codes[name]) for name in trees}


def row(label: str, result: dict[str, tuple]) -> str:
    (tb, cb), (ta, ca) = result["before"], result["after"]
    codes = ", ".join(map(str, sorted(ca))) + ("" if ca == cb else
                                                f" (before: {', '.join(map(str, sorted(cb)))})")
    ratio = statistics.median(ta) / statistics.median(tb)
    return (f"| {label} | {min(tb):.3f} | {statistics.median(tb):.3f} | {min(ta):.3f} | "
            f"{statistics.median(ta):.3f} | {ratio:.2f} | {codes} |")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", default="main", help="git revision of the BEFORE tree")
    ap.add_argument("--runs", type=int, default=7, help="counted runs per command and tree")
    ap.add_argument("--set", choices=sorted(SETS), default="startup",
                    help="startup: commands that do no work; run: whole NumPy runs")
    ap.add_argument("-o", "--output", type=Path, default=None)
    args = ap.parse_args(argv)
    t0, load0 = time.perf_counter(), os.getloadavg()[0]
    after = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
                           check=True, capture_output=True, text=True).stdout.strip()
    dirty = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "rbench",
                            "adapters"],
                           check=True, capture_output=True, text=True).stdout.strip()
    with tempfile.TemporaryDirectory() as tmp:
        before = export(args.before, Path(tmp))
        trees = {"before": Path(tmp), "after": ROOT}
        rows = [row(label, paired(trees, cli_args, args.runs))
                for label, cli_args in SETS[args.set]]
    for r in rows:
        print(r, file=sys.stderr)
    body = ["| command | before min (s) | before median (s) | after min (s) | "
            "after median (s) | after / before (medians) | exit status |",
            "|---|---|---|---|---|---|---|", *rows, "",
            f"Before: git {args.before}" + ("" if before.startswith(args.before) else
                                            f" ({before})") + f"; after: this tree at {after}"
            + (" with uncommitted changes under rbench/ or adapters/" if dirty else "") + "."]
    return finish("cli_startup_bench.py", argv, t0, load0,
                  f"whole process, Python {sys.version.split()[0]}, {args.runs} alternating "
                  f"runs per command and tree after one warm-up each", body, args.output)


if __name__ == "__main__":
    sys.exit(main())

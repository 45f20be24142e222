"""The CLI starts light (issue 23: a slow CLI): importing :mod:`rbench.cli`, building its
whole command tree, rendering every command's ``--help``, ``--version`` and an argument
error load none of the heavy libraries -- the numerics, the plotting, the back-ends, nor
:mod:`rbench.api`, which imports nearly everything.  Commands import the door inside their
bodies.  The check is on ``sys.modules`` of a fresh interpreter, never on a time
(``benchmarks/cli_startup_bench.py`` times the whole process)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: what ``rbench --help`` and the like must not load
HEAVY = ("numpy", "scipy", "pandas", "matplotlib", "gtsam", "g2o", "g2opy", "pyarrow", "tqdm",
         "rbench.api")

_CHILD = """
import json, sys
import click
from rbench.cli import main

def walk(cmd, ctx):
    cmd.get_help(ctx)                                    # every option's help and choices
    for name in getattr(cmd, "commands", {}):
        sub = cmd.commands[name]
        walk(sub, click.Context(sub, info_name=name, parent=ctx))

ctx = click.Context(main, info_name="rbench")
main.to_info_dict(ctx)
walk(main, ctx)
codes = []
for argv in (["--version"], ["--help"], ["run", "--help"], ["run", "--no-such-flag"],
             ["inject", "--model", "nonsense"], ["thresholds"]):
    try:
        main(argv, prog_name="rbench", standalone_mode=True)
    except SystemExit as exc:
        codes.append(exc.code)
loaded = {m if m in HEAVY else m.partition(".")[0] for m in sys.modules}
print(json.dumps({"codes": codes, "heavy": sorted(loaded & set(HEAVY))}))
"""


def _child() -> dict:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])]))
    r = subprocess.run([sys.executable, "-c", f"HEAVY = {HEAVY!r}\n" + _CHILD],
                       capture_output=True, text=True, env=env, cwd=ROOT, timeout=120)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_help_version_and_argument_errors_load_no_heavy_module():
    out = _child()
    assert out["codes"] == [0, 0, 0, 2, 2, 2], out     # each one ran, the errors as usage errors
    assert out["heavy"] == [], ("the CLI's start-up imports " + ", ".join(out["heavy"])
                                + ": import them inside the command that needs them")


def test_a_run_on_numpy_loads_neither_scipy_stats_nor_gtsam():
    """A whole ``rbench run`` on the NumPy engine (with the robust chordal start and a
    gated GNC, which state their gates as chi-square quantiles) loads neither
    ``scipy.stats`` (0.3-1 s to import: rbench.numerics.chi2 computes the quantile) nor
    GTSAM (0.2-0.4 s: the record lists its version without importing it; g2opy's import
    check stays, 0.01 s)."""
    code = ("import json, sys\nfrom rbench.cli import main\n"
            "try:\n    main(['run', '--method', 'gnc-tls-fast-gate', '--init', 'robust-chordal',"
            " '--outliers', '0.1', '-q', '--json'], prog_name='rbench')\n"
            "except SystemExit as exc:\n    assert not exc.code, exc.code\n"
            "print(json.dumps(sorted(m for m in ('scipy.stats', 'gtsam')"
            " if m in sys.modules)))")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])]))
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                       cwd=ROOT, timeout=300)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout.strip().splitlines()[-1]) == []

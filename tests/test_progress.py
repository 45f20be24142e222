"""Progress of one run (issue 23): :func:`rbench.api.run` names each step as it starts, and
``rbench run`` shows them on stderr (:class:`rbench.cli.progress.StageProgress`) -- a live
line on a terminal, plain lines off one once a step lasts, nothing with ``--quiet`` and
never on stdout."""
from __future__ import annotations

import fcntl
import io
import json
import os
import pty
import struct
import subprocess
import sys
import termios
import threading
from pathlib import Path

import pytest

from click.testing import CliRunner

from rbench import api
from rbench.cli import main
from rbench.cli import progress as progress_mod
from rbench.cli.progress import StageProgress

ROOT = Path(__file__).resolve().parents[1]


def test_the_api_names_each_step():
    stages = []
    preset = api.preset("robust-start")
    api.run(api.RunSpec(outliers=api.OutlierSpec(ratio=0.2, seed=1), preset=preset.name,
                        method=api.MethodSpec.parse(preset.method),
                        options=api.SolveOptions(initial=preset.init)), progress=stages.append)
    assert stages[0].startswith("loading manhattan2d-1k and injecting outliers")
    assert stages[1].startswith("reference") and stages[2] == "initial guess robust-chordal"
    assert stages[3].startswith("solving ") and stages[-1] == "measuring"


class _Tty(io.StringIO):
    def isatty(self):
        return True


def test_plain_lines_off_a_terminal_once_a_step_lasts(monkeypatch):
    monkeypatch.setattr(progress_mod, "QUIET_S", 0.0)
    out = io.StringIO()
    with StageProgress(stream=out) as p:
        p("solving dcs on numpy")
    assert out.getvalue().startswith("rbench: solving dcs on numpy (")
    monkeypatch.setattr(progress_mod, "QUIET_S", 1e9)      # a quick step: nothing
    out = io.StringIO()
    with StageProgress(stream=out) as p:
        p("solving dcs on numpy")
    assert out.getvalue() == ""


def test_a_live_line_on_a_terminal_erased_at_the_end():
    """tqdm draws the step, its detail and the elapsed times; closing erases the line."""
    out = _Tty()
    with StageProgress(stream=out) as p:
        p("initial guess robust-chordal")
        p.detail("iteration 3, cost 12.5")
        p._draw()
    frames = out.getvalue().split("\r")
    assert any(f.startswith("initial guess robust-chordal (00:00, 00:00 in all)")
               for f in frames)
    assert any(f.startswith("initial guess robust-chordal: iteration 3, cost 12.5 (00:00")
               for f in frames)
    assert frames[-1] == "" and frames[-2].strip() == ""       # blanked, cursor at column 0


def test_quiet_and_json_keep_the_output_clean():
    out = _Tty()
    with StageProgress(enabled=False, stream=out) as p:
        p("solving")
    assert out.getvalue() == ""
    r = CliRunner().invoke(main, ["run", "--method", "l2", "--json", "-q"],
                           catch_exceptions=False)
    assert r.exit_code == 0
    json.loads(r.stdout)


class _Recorder:
    """A progress callback with a ``detail``: what ``rbench run`` hands the API."""

    def __init__(self):
        self.stages, self.details = [], []

    def __call__(self, stage):
        self.stages.append(stage)

    def detail(self, text):
        self.details.append((self.stages[-1], text))


def test_an_outer_loop_reports_each_inner_solve():
    """GNC (rbench's loop around the engine's inner solve) says after every inner solve
    where it stands; the last report's kept loop closures are the record's accepted ones
    before the final polish."""
    rec = _Recorder()
    out = api.run(api.RunSpec(outliers=api.OutlierSpec(ratio=0.3, seed=1),
                              method=api.MethodSpec.parse("gnc-tls-fast")), progress=rec)
    assert rec.details, "no per-iteration progress"
    assert all(stage.startswith("solving gnc-tls-fast") for stage, _ in rec.details)
    first, last = rec.details[0][1], rec.details[-1][1]
    assert first.startswith("outer iteration 1, ")
    n = int(last.split("outer iteration ")[1].split(",")[0])
    assert n == len(rec.details) and n >= out.record.extra["gnc_outer_iterations"]
    loops = out.record.loop_closures
    assert f"of {loops} loop closures kept" in last


def test_a_native_solve_reports_no_iterations():
    rec = _Recorder()
    api.run(api.RunSpec(outliers=api.OutlierSpec(ratio=0.3, seed=1),
                        method=api.MethodSpec.parse("dcs")), progress=rec)
    assert rec.details == []


def _on_a_terminal(*args: str, columns: int = 0) -> tuple[bytes, str]:
    """``rbench run ARGS --json`` in a subprocess whose stderr is a pseudo-terminal of
    ``columns`` columns (0: never sized): what it drew there, and its stdout."""
    master, slave = pty.openpty()
    if columns:
        fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, columns, 0, 0))
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])]))
    proc = subprocess.Popen([sys.executable, "-m", "rbench.cli", "run", *args, "--json"],
                            stdout=subprocess.PIPE, stderr=slave, stdin=subprocess.DEVNULL,
                            env=env, cwd=ROOT)
    os.close(slave)
    drawn = []
    reader = threading.Thread(target=lambda: drawn.extend(iter(_reads(master), b"")))
    reader.start()
    stdout = proc.communicate()[0].decode()
    reader.join()
    os.close(master)
    assert proc.returncode == 0, stdout
    return b"".join(drawn), stdout


def _reads(fd: int):
    """``os.read`` of ``fd`` until the other end is closed (Linux reports EIO)."""
    def read():
        try:
            return os.read(fd, 65536)
        except OSError:
            return b""
    return read


@pytest.mark.parametrize("columns", [0, 60])
def test_a_terminal_gets_tqdm_s_live_line(columns):
    """On a pseudo-terminal the run draws tqdm's line (carriage returns, each step with its
    elapsed times; cut to the terminal's width when it has one) and erases it; stdout is
    the JSON record."""
    drawn, stdout = _on_a_terminal("--method", "l2", columns=columns)
    frames = drawn.decode().split("\r")
    assert any(f.startswith("loading manhattan2d-1k") and "(00:0" in f for f in frames)
    assert any(f.startswith("solving l2 on numpy") for f in frames)
    assert frames[-1] == "" and frames[-2].strip() == ""
    if columns:
        assert max(len(f) for f in frames) < columns
    assert json.loads(stdout)["method"] == "l2"


def test_quiet_draws_nothing_on_a_terminal():
    drawn, stdout = _on_a_terminal("--method", "l2", "-q")
    assert drawn == b""
    assert json.loads(stdout)["status"] == "converged"


def test_the_detail_follows_the_step_and_a_new_step_clears_it(monkeypatch):
    monkeypatch.setattr(progress_mod, "QUIET_S", 0.0)
    monkeypatch.setattr(progress_mod, "EVERY_S", 0.0)
    out = io.StringIO()
    with StageProgress(stream=out) as p:
        p("solving gnc-tls on numpy")
        p.detail("outer iteration 3, 12 inner, 900 of 1368 loop closures kept, cost 1.5")
        p._draw()
        p("measuring")
        p._draw()
    lines = out.getvalue().splitlines()
    assert any(l.startswith("rbench: solving gnc-tls on numpy: outer iteration 3, 12 inner")
               for l in lines)
    assert not any("measuring:" in l for l in lines)

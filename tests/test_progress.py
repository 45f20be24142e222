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
    solved = [text for _, text in rec.details if " inner, " in text]   # after each solve
    first, last = solved[0], solved[-1]
    assert first.startswith("outer iteration 1, ")
    n = int(last.split("outer iteration ")[1].split(",")[0])
    assert n == len(solved) and n >= out.record.extra["gnc_outer_iterations"]
    loops = out.record.loop_closures
    assert f"of {loops} loop closures kept" in last


def _details(method: str, adapter: str = "numpy", **options):
    """The record and the details one run reports (numpy or gtsam, 30 % outliers)."""
    rec = _Recorder()
    out = api.run(api.RunSpec(outliers=api.OutlierSpec(ratio=0.3, seed=1), adapter=adapter,
                              method=api.MethodSpec.parse(method),
                              options=api.SolveOptions(**options)), progress=rec)
    return out.record, [text for _, text in rec.details]


@pytest.mark.parametrize("adapter", ["numpy", "gtsam"])
def test_a_native_solve_reports_each_iteration(adapter):
    """The library's own solve (here LM with the DCS kernel) says after every iteration
    where it stands: the number, the cost, LM's lambda."""
    record, details = _details("dcs", adapter)
    assert len(details) == record.iterations > 1
    assert details[0].startswith("iteration 1, cost ") and ", lambda " in details[0]
    assert details[-1].startswith(f"iteration {record.iterations}, cost ")


def test_a_one_shot_ceres_solve_relays_the_helper_s_iterations():
    """The Ceres helper prints a progress line per iteration on stderr (SPEC's
    ``progress``, asked for only when someone watches); the adapter relays each as it comes
    and keeps it out of the stderr a failure would carry."""
    from adapters.ceres_backend.adapter import CeresAdapter

    av = CeresAdapter().available()
    if not av.ok:
        if os.environ.get("RBENCH_REQUIRE_CERES") == "1":
            pytest.fail(f"RBENCH_REQUIRE_CERES=1 but {av.reason}")
        pytest.skip(av.reason)
    record, details = _details("dcs", "ceres")
    assert len(details) == record.iterations > 1
    assert details[0].startswith("iteration 1, cost ") and ", lambda " in details[0]
    assert "progress" not in record.message


def test_relayed_progress_lines_come_as_written_and_a_timeout_still_kills():
    """The relay reads the helper's stderr while it runs: a line written before the helper
    hangs arrives, other stderr is kept, and overrunning the time limit still gives None
    (the group killed), as without progress."""
    from adapters.ceres_backend.adapter import _run

    got = []
    child = ("import sys, time\n"
             "print('rbench_ceres progress {\"iteration\": 1, \"cost\": 2.5}', file=sys.stderr,"
             " flush=True)\n"
             "print('a warning', file=sys.stderr, flush=True)\n"
             "END")
    assert _run([sys.executable, "-c", child.replace("END", "time.sleep(60)")], 1.0, [],
                got.append) is None
    assert got == [{"iteration": 1, "cost": 2.5}]
    done = _run([sys.executable, "-c", child.replace("END", "print('out')")], 60.0, [],
                got.append)
    assert done.stdout == "out\n" and done.stderr == "a warning\n" and len(got) == 2


def test_gauss_newton_reports_no_lambda():
    record, details = _details("l2", algorithm="gn")
    assert len(details) == record.iterations and "lambda" not in details[0]


def test_the_engines_inner_solves_report_each_iteration():
    """Within rbench's outer loop the engine's inner iterations are reported too, each
    with its outer iteration and the loop closures that iteration's weights keep; the
    inner lines of an outer iteration add up to its count."""
    record, details = _details("gnc-tls")
    inner = [d for d in details if ", inner iteration " in d]
    after = [d for d in details if " inner, " in d]
    assert inner[0].startswith("outer iteration 1, inner iteration 1, cost ")
    assert "loop closures kept" in inner[0] and ", lambda " in inner[0]
    total = int(after[-1].split(", ")[1].split(" inner")[0])
    assert len(inner) == total


def test_gtsam_gnc_reports_its_inner_lm_iterations():
    """GncLMOptimizer runs its own loop: the iteration hook on its base LM parameters sees
    every inner iteration, and a new inner solve starts where GTSAM's count restarts at 1
    (outer iteration 1 is the least-squares solve, as rbench's loop counts)."""
    record, details = _details("gnc-tls", "gtsam")
    assert len(details) == record.extra["inner_iterations"]
    assert details[0].startswith("outer iteration 1, inner iteration 1, cost ")
    last = int(details[-1].split(",")[0].removeprefix("outer iteration "))
    assert last == record.iterations + 1          # GTSAM counts the solves after the first
    assert "kept" not in details[0]                # GTSAM exposes no weights before the end


@pytest.mark.parametrize("adapter", ["numpy", "gtsam"])
def test_off_a_terminal_a_run_prints_inner_iterations(adapter, monkeypatch):
    """``rbench run`` off a terminal prints a plain line when one is due with the newest
    detail (here every one is due): inner iterations on stderr, the record alone on
    stdout."""
    monkeypatch.setattr(progress_mod, "QUIET_S", 0.0)
    monkeypatch.setattr(progress_mod, "EVERY_S", 0.0)
    r = CliRunner().invoke(main, ["run", "--method", "gnc-tls", "--outliers", "0.3",
                                  "--seed", "1", "--adapter", adapter, "--json"],
                           catch_exceptions=False)
    assert r.exit_code == 0, r.output
    assert f"rbench: solving gnc-tls on {adapter}: outer iteration 1, inner iteration 1, " \
           "cost " in r.stderr
    assert json.loads(r.stdout)["adapter"] == adapter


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

"""Progress of one run (issue 23): :func:`rbench.api.run` names each step as it starts, and
``rbench run`` shows them on stderr (:class:`rbench.cli.progress.StageProgress`) -- a live
line on a terminal, plain lines off one once a step lasts, nothing with ``--quiet`` and
never on stdout."""
from __future__ import annotations

import io
import json

from click.testing import CliRunner

from rbench import api
from rbench.cli import main
from rbench.cli import progress as progress_mod
from rbench.cli.progress import StageProgress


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
    out = _Tty()
    with StageProgress(stream=out) as p:
        p("initial guess robust-chordal")
    text = out.getvalue()
    assert "\rinitial guess robust-chordal" in text.replace("\033[K", "")
    assert text.endswith("\r\033[K")


def test_quiet_and_json_keep_the_output_clean():
    out = _Tty()
    with StageProgress(enabled=False, stream=out) as p:
        p("solving")
    assert out.getvalue() == ""
    r = CliRunner().invoke(main, ["run", "--method", "l2", "--json", "-q"],
                           catch_exceptions=False)
    assert r.exit_code == 0
    json.loads(r.stdout)

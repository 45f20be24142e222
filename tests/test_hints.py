"""Hints (issue 23): a start that puts many true loop closures outside the χ²(0.99) gate
is named, with the remedy, on ``rbench run`` -- not for L2, a robust start or the preset,
and never on stdout under ``--json``."""
from __future__ import annotations

import json

from click.testing import CliRunner

from rbench import api
from rbench.cli import main
from rbench.run.hints import START_GATE_SHARE, start_hint


def _run(method: str, init: str = "file"):
    return api.run(api.RunSpec(method=api.MethodSpec.parse(method),
                               options=api.SolveOptions(initial=init))).record


def test_the_odometry_start_of_the_default_dataset_gets_the_hint():
    """manhattan2d-1k's own start puts 93 % of its (all true) loop closures outside the
    gate: DCS on the clean graph then rejects hundreds of them -- the hint says why."""
    rec = _run("dcs")
    assert rec.init_true_loops_over_gate > START_GATE_SHARE
    hint = start_hint(rec)
    assert hint is not None and "robust-start" in hint and "--init robust-chordal" in hint
    assert f"{rec.init_true_loops_over_gate:.0%}" in hint


def test_no_hint_where_the_start_does_not_matter_or_is_already_robust():
    assert start_hint(_run("l2")) is None
    assert start_hint(_run("dcs", init="ground-truth")) is None
    preset = api.preset("robust-start")
    rec = api.run(api.RunSpec(method=api.MethodSpec.parse(preset.method), preset=preset.name,
                              options=api.SolveOptions(initial=preset.init))).record
    assert start_hint(rec) is None


def test_run_prints_it_but_json_stays_the_record():
    r = CliRunner().invoke(main, ["run", "--method", "dcs"], catch_exceptions=False)
    assert r.exit_code == 0 and "hint: the start puts" in r.output
    r = CliRunner().invoke(main, ["run", "--method", "dcs", "--json"], catch_exceptions=False)
    assert r.exit_code == 0 and "hint" not in r.stdout
    json.loads(r.stdout)

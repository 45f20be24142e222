"""Old flag spellings keep working for one release, with a one-line warning, and mean the
same run as the new spelling (same spec hash)."""
from __future__ import annotations

import json

from click.testing import CliRunner

from rbench.cli import main

BASE = ["run", "--dataset", "synthetic:manhattan2d?n_poses=60&seed=1", "--method", "huber",
        "--json"]


def _run(*flags):
    return CliRunner().invoke(main, [*BASE, *flags])


def test_old_spellings_warn_and_run_the_same(monkeypatch):
    from rbench import errors

    monkeypatch.setattr(errors, "_SAID", set())     # each warning is said once per process
    new = _run("--probability", "0.95", "--init", "odometry")
    old = _run("--prob", "0.95", "--initial", "odometry")
    assert new.exit_code == old.exit_code == 0, (new.output, old.output)
    warnings = [line for line in old.stderr.splitlines() if line.startswith("rbench: warning:")]
    assert any("--prob is deprecated, use --probability" in w for w in warnings), old.stderr
    assert any("--initial is deprecated, use --init" in w for w in warnings), old.stderr
    assert "deprecated" not in new.stderr
    assert json.loads(new.stdout)["spec_hash"] == json.loads(old.stdout)["spec_hash"]


def test_both_spellings_is_a_usage_error():
    r = _run("--init", "odometry", "--initial", "file")
    assert r.exit_code == 2 and "give --init or its old spelling --initial, not both" in r.output

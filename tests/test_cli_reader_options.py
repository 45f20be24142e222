"""Reader options (--skip-unknown, --toro-dialect, --indefinite, --equiv) on every command
that loads a dataset (docs/cli.md: run, crosscheck, inject, convert, datasets info),
through click's CliRunner on real files: a reader error names an option the command has,
and giving that option reads the file."""
import json
import re

import pytest
from click.testing import CliRunner

from rbench import api
from rbench.cli import main

DATASET = "synthetic:manhattan2d?n=40&seed=3"


def cli(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


@pytest.fixture(scope="module")
def landmarks(tmp_path_factory):
    """A small g2o graph with a landmark line rbench does not read."""
    path = tmp_path_factory.mktemp("reader") / "landmarks.g2o"
    api.write_graph(api.load_graph(DATASET), path)
    path.write_text(path.read_text() + "VERTEX_XY 999 1.0 2.0\n")
    return path


@pytest.fixture(scope="module")
def equiv(tmp_path_factory):
    """A small TORO graph with an EQUIV line (ignored by default)."""
    path = tmp_path_factory.mktemp("reader") / "equiv.graph"
    api.write_graph(api.load_graph(DATASET), path, "toro")
    path.write_text(path.read_text() + "EQUIV 0 1\n")
    return path


def commands(src, tmp):
    """Each command that loads a dataset, reading ``src`` (a path) with a cheap job."""
    return {
        "run": ["run", "--dataset", src, "--method", "l2", "--json"],
        "crosscheck": ["crosscheck", "--dataset", src, "--methods", "l2", "--adapters", "numpy",
                       "--json"],
        "inject": ["inject", src, "--count", "2", "-o", tmp / "out.g2o"],
        "convert": ["convert", src, tmp / "out.graph"],
        "datasets info": ["datasets", "info", src, "--json"],
    }


def help_flags(name: str) -> set[str]:
    """The long options the command ``name``'s --help lists."""
    return set(re.findall(r"--[a-z][a-z-]+", cli(*name.split(), "--help").output))


@pytest.mark.parametrize("name", ["run", "crosscheck", "inject", "convert", "datasets info"])
def test_skip_unknown_is_suggested_and_honoured_on_every_loading_command(
        name, landmarks, tmp_path):
    args = commands(landmarks, tmp_path)[name]
    r = cli(*args)
    assert r.exit_code == 1, r.output
    lines = [line for line in r.output.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("rbench: error: "), r.output
    assert f"{landmarks}:" in lines[0] and "unknown tag 'VERTEX_XY'" in lines[0]
    suggested = set(re.findall(r"--[a-z][a-z-]+", lines[0]))
    assert suggested == {"--skip-unknown"} and suggested <= help_flags(name)
    r = cli(*args, "--skip-unknown")
    assert r.exit_code == 0, r.output


def test_run_records_the_reader_options_it_was_given(landmarks):
    r = cli("run", "--dataset", landmarks, "--method", "l2", "--json", "--skip-unknown")
    assert r.exit_code == 0, r.output
    rec = json.loads(r.stdout)
    assert rec["extra"]["read"] == {"skip_unknown": True} and rec["status"] == "converged"
    plain = json.loads(cli("run", "--dataset", DATASET, "--method", "l2", "--json").stdout)
    assert "read" not in (plain["extra"] or {})       # none given: nothing stated


@pytest.mark.parametrize("name", ["run", "crosscheck"])
def test_equiv_error_reaches_the_reader(name, equiv, tmp_path):
    args = commands(equiv, tmp_path)[name]
    assert cli(*args).exit_code == 0                  # ignored by default
    r = cli(*args, "--equiv", "error")
    assert r.exit_code == 1 and "EQUIV lines are not accepted" in r.output, r.output


@pytest.mark.parametrize("name", ["run", "crosscheck"])
def test_toro_dialect_reaches_the_reader(name, equiv, tmp_path):
    """The file is written in TORO's order; read as iSAM's, its information differs, and
    the record's cost with it."""
    args = commands(equiv, tmp_path)[name]
    a = json.loads(cli(*args, "--toro-dialect", "toro").stdout)
    b = cli(*args, "--toro-dialect", "isam")
    rec = (lambda d: d if name == "run" else d[0]["record"])
    if b.exit_code == 0:
        assert rec(a)["cost"] != rec(json.loads(b.stdout))["cost"]
    else:
        assert b.exit_code == 1 and "positive definite" in b.output, b.output

"""A plugin from outside rbench -- ``tests/plugins/rbench_toy.py`` with its own
``.dist-info`` (entry point ``rbench.adapters: toy``) -- adds a back-end (``toy``: its
capability table, an inner solve with fixed weights) and a method (``toy-irls``, a plugin
strategy), and both run through every door: ``rbench run``, a sweep, the API and the
adapter contract, with no file under ``rbench/`` or ``adapters/`` naming them."""
from __future__ import annotations

import importlib
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rbench.solve.contract import AdapterContract, corrupted_graph

PLUGIN = Path(__file__).resolve().parent / "plugins"
ROOT = Path(__file__).resolve().parents[1]
DATASET = "synthetic:manhattan2d?n_poses=300&seed=2"
CONFIG = f"""name = "toy"
datasets = ["{DATASET}"]
adapters = ["toy", "numpy"]
seeds = 1

[outliers]
model = "random"
ratio = [0.1]

[[methods]]
name = "toy-irls"

[[methods]]
name = "gnc-tls"
"""


@pytest.fixture
def toy(monkeypatch):
    """The plugin's folder on this process's path and on its children's."""
    monkeypatch.syspath_prepend(str(PLUGIN))
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(
        [str(PLUGIN), str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])]))
    importlib.invalidate_caches()
    from rbench.solve.interface import get_adapter

    return get_adapter("toy")


def _cli(*args, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rbench.cli", *args], capture_output=True,
                          text=True, cwd=cwd, timeout=600)


def test_nothing_in_rbench_names_the_plugin():
    """The plugin's names appear nowhere in rbench's or the back-ends' code."""
    for pkg in ("rbench", "adapters"):
        for f in (ROOT / pkg).rglob("*.py"):
            text = f.read_text(encoding="utf-8")
            assert "toy-irls" not in text and "rbench_toy" not in text, f


def test_the_plugin_is_discovered_with_its_method(toy):
    from rbench.robust.methods import MethodSpec, method_matrix

    assert toy.name == "toy"
    m = MethodSpec.parse("toy-irls")
    assert (m.strategy, m.kernel, m.label) == ("toy-irls", "cauchy", "toy-irls")
    assert "toy-irls" in method_matrix()
    assert toy.supports(MethodSpec.parse("huber")).startswith("toy cannot run huber")
    assert toy.supports(MethodSpec.parse("sc")) is not True
    for name in ("l2", "gnc-tls", "toy-irls"):
        assert toy.supports(MethodSpec.parse(name)) is True, name


@pytest.mark.parametrize("adapter", ["toy", "numpy"])
def test_rbench_run_runs_the_plugin(toy, adapter, tmp_path):
    """``rbench run`` with the plugin's method on the plugin's back-end and on rbench's."""
    p = _cli("run", "--adapter", adapter, "--method", "toy-irls", "--dataset", DATASET,
             "--outliers", "0.1", "--seed", "3", "--json")
    assert p.returncode == 0, p.stderr
    rec = json.loads(p.stdout)
    assert (rec["adapter"], rec["method"], rec["status"]) == (adapter, "toy-irls", "converged")
    # a plain Cauchy IRLS from the file's start: every false loop closure found, some true
    # ones flagged too (precision, recall and ATE are the same on both back-ends: the sweep)
    assert rec["recall"] > 0.9 and rec["precision"] > 0.5, rec
    assert rec["ate_trans_m"] < 0.5, rec


def test_toy_least_squares_matches_numpy(toy):
    from rbench import api

    runs = [api.run(api.RunSpec(dataset=DATASET, adapter=a,
                                method=api.MethodSpec("l2"))).record for a in ("toy", "numpy")]
    assert all(r.status == "converged" for r in runs), [r.message for r in runs]
    assert abs(runs[0].cost - runs[1].cost) <= 1e-6 * runs[1].cost
    assert abs(runs[0].ate_trans_m - runs[1].ate_trans_m) < 1e-4


def test_a_sweep_runs_the_plugin(toy, tmp_path):
    """A sweep over the plugin's back-end and method next to rbench's, stored like any."""
    cfg = tmp_path / "toy.toml"
    cfg.write_text(CONFIG)
    store = tmp_path / "runs.db"
    p = _cli("sweep", str(cfg), "--store", str(store), cwd=tmp_path)
    assert p.returncode == 0, p.stdout + p.stderr
    from rbench.store import Store

    rows = {(r.adapter, r.method): r for r in Store(store).records(sweep="toy")}
    assert set(rows) == {(a, m) for a in ("toy", "numpy") for m in ("toy-irls", "gnc-tls")}
    assert all(r.status == "converged" for r in rows.values()), \
        {k: r.message for k, r in rows.items()}
    a, b = rows[("toy", "toy-irls")], rows[("numpy", "toy-irls")]
    assert a.precision == b.precision and a.recall == b.recall
    assert np.isclose(a.ate_trans_m, b.ate_trans_m, rtol=1e-3, atol=1e-5)


def test_toy_irls_finds_the_outliers_on_every_backend(toy):
    from rbench.robust.methods import MethodSpec
    from rbench.solve.interface import discover

    g = corrupted_graph()
    for name, la in discover().items():
        if la.obj is None or not la.obj.available().ok:
            continue
        r = la.obj.solve(g, MethodSpec.parse("toy-irls"), None)
        out, inl = r.weights[g.is_outlier], r.weights[g.loop_mask & ~g.is_outlier]
        assert out.max() < 0.5 and out.max() < inl.min(), name


class TestToyContract(AdapterContract):
    """The adapter contract, as the plugin's own tests would run it."""

    library_versions = {"scipy": "1."}
    cost_rtol = 1e-8

    @pytest.fixture
    def adapter(self, toy):
        return toy

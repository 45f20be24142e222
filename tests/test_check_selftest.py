"""``rbench check`` checks itself: deliberate changes to a copy of rbench each fail it.

A copy of ``rbench/`` and ``adapters/`` is made, a baseline is written from it on a small
config (real sweeps, the NumPy engine and GTSAM), and then each change of issue 20 is
applied to the copy in turn: Huber's default threshold x1.05, the DCS weight x1.05, GNC
stopping one outer iteration early, a uniform delay in every NumPy LM iteration (CPU work,
about 60 ms on a quiet machine: unlike a sleep it stretches with the machine's load, as the
yardstick does, so the test holds at any load).  Each
must make the check exit 4 with the findings that name it; the unchanged copy must pass
(so a check that always fails cannot pass this test either).

A change is a text substitution in the copy's source; a substitution whose target text is
gone fails the test with the file and text (update the target when the code moves).
"""
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

CONFIG = '''
name = "selftest"
datasets = ["synthetic:manhattan2d?n=120&seed=3"]
adapters = ["numpy", "gtsam"]
seeds = [1]
[outliers]
ratio = [0.0, 0.3]
[[methods]]
name = "l2"
[[methods]]
name = "huber"
[[methods]]
name = "dcs"
[[methods]]
name = "gnc-tls-restart"
[[exclude]]
ratio = 0.3
method = "l2"
[[exclude]]
method = "gnc-tls-restart"
adapter = "gtsam"
[check]
repeats = 2
jobs = 2
[check.tolerances]
adapter_time = { factor = 5.0 }    # runs of milliseconds: their sums are noisier than CI's
'''

# (file, target text, replacement): each one change of the issue
CHANGES = {
    "huber-default": ("rbench/robust/kernels.py", '"huber", "sigma", 1.345,',
                      '"huber", "sigma", 1.345 * 1.05,'),
    "dcs-weight": ("rbench/robust/kernels.py", "out[1] = np.where(inner, 1.0, 4.0 * t * t)",
                   "out[1] = np.where(inner, 1.0, 4.0 * t * t) * 1.05"),
    "gnc-early": ("rbench/robust/gnc.py",
                  "        prev_cost = cost\n        mu = update_mu(loss, mu, method.gnc_step)\n"
                  "    return _polished(",
                  "        prev_cost = cost\n        mu = update_mu(loss, mu, method.gnc_step)\n"
                  "        if converged(loss, weights(loss, x2(X)[robust], mu, cbar2), mu):\n"
                  "            break\n"
                  "    return _polished("),
    "numpy-delay": ("adapters/numpy_irls/solver.py", "    for it in range(1, max_it + 1):\n",
                    "    for it in range(1, max_it + 1):\n"
                    "        sum(i * i for i in range(1_000_000))\n"),
}


@pytest.fixture(scope="module")
def copy(tmp_path_factory):
    """``(copy root, config, baseline)``: the copy and a baseline made from it."""
    root = tmp_path_factory.mktemp("selftest")
    for pkg in ("rbench", "adapters"):
        shutil.copytree(ROOT / pkg, root / pkg,
                        ignore=shutil.ignore_patterns("__pycache__", "build"))
    cfg = root / "selftest.toml"
    cfg.write_text(CONFIG)
    base = root / "baseline.json"
    r = check(root, cfg, base, "--update")
    assert r.returncode == 0, r.stdout + r.stderr
    return root, cfg, base


def check(root: Path, cfg: Path, base: Path, *extra) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(root)}
    return subprocess.run([sys.executable, "-m", "rbench.cli", "check", "--config", str(cfg),
                           "--baseline", str(base), "--junit", str(root / "check.xml"),
                           *extra], cwd=root, env=env, capture_output=True, text=True,
                          timeout=600)


def failing(root: Path) -> dict:
    """``{run id: {failing metric: verdict}}`` from the check's JUnit file."""
    from xml.etree import ElementTree as ET

    out: dict = {}
    for case in ET.parse(root / "check.xml").getroot().iter("testcase"):
        for f in case.findall("failure"):
            out.setdefault(case.get("name"), {})[f.get("type")] = f.get("message").split(":")[0]
    return out


def check_changed(copy, name: str) -> tuple[subprocess.CompletedProcess, dict]:
    """The check of the copy with change ``name`` applied (then undone): it must fail;
    returns the process and :func:`failing`."""
    root, cfg, base = copy
    rel, old, new = CHANGES[name]
    path = root / rel
    text = path.read_text()
    assert text.count(old) == 1, f"{rel}: the text to change is gone or repeated: {old!r}"
    path.write_text(text.replace(old, new))
    try:
        r = check(root, cfg, base)
    finally:
        path.write_text(text)
    assert r.returncode == 4, r.stdout + r.stderr
    return r, failing(root)


def test_the_unchanged_copy_passes(copy):
    root, cfg, base = copy
    r = check(root, cfg, base)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "no change" in r.stdout and failing(root) == {}
    doc = json.loads(base.read_text())
    assert doc["format_version"] == 2 and doc["yardstick"]["seconds"] > 0


@pytest.mark.slow
@pytest.mark.parametrize("name, expect", [
    # a kernel default: every adapter's Huber runs, clean graphs included
    ("huber-default", {("huber", "numpy", "clean"), ("huber", "gtsam", "clean"),
                       ("huber", "numpy", "random"), ("huber", "gtsam", "random")}),
    # a kernel weight: rbench's own kernels (GTSAM runs its native DCS)
    ("dcs-weight", {("dcs", "numpy", "random")}),
    # GNC's outer loop (GTSAM runs its own GncOptimizer and no variant)
    ("gnc-early", {("gnc-tls-restart", "numpy", "random")}),
])
def test_a_changed_algorithm_fails(copy, name, expect):
    r, runs = check_changed(copy, name)
    hit = {(rid.split("|")[2], rid.split("|")[3], rid.split("|")[1].split()[0])
           for rid in runs if "|" in rid}
    assert expect <= hit, r.stdout
    assert all(not m.startswith("adapter ") for m in runs), r.stdout   # accuracy, not time


@pytest.mark.slow
def test_a_uniform_delay_in_one_adapter_fails(copy):
    r, runs = check_changed(copy, "numpy-delay")
    numpy_total = next(k for k in runs if k.startswith("adapter numpy"))
    assert runs[numpy_total] == {"adapter_time": "slower"}
    assert not any(k.startswith("adapter gtsam") for k in runs), r.stdout
    assert all(set(v) <= {"time_ratio", "adapter_time"} for v in runs.values()), r.stdout

"""Running sweeps: every run isolated (a hang is killed, a crash is one failed run), the
store keyed by run, resumed after SIGKILL with nothing lost or duplicated, and the same
sweep on a real Dask LocalCluster."""
import os
import signal
import subprocess
import sys
import time
from importlib import metadata

import pytest

from rbench.solve import interface as adapter_mod
from rbench import sweep
from rbench.robust.methods import STRATEGIES
from rbench.solve.backend import Backend, BaseProblem
from rbench.solve.interface import NATIVE, Availability, Capabilities, Support
from rbench.store import Store

SMALL = '''
name = "small"
datasets = ["synthetic:manhattan2d?n=80&seed=3"]
adapters = ["numpy", "gtsam"]
seeds = 2
[outliers]
ratio = [0.0, 0.3]
[[methods]]
name = "cauchy"
[[methods]]
name = "gnc-tls"
'''
N_SMALL = 1 * (1 + 2) * 2 * 2      # datasets x (clean + seeds) x methods x adapters


def cfg(tmp_path, text=SMALL, name="small.toml"):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


def test_sweep_stores_every_run_and_resumes(tmp_path):
    store = Store(tmp_path / "r.sqlite")
    s = sweep.load(cfg(tmp_path))
    first = sweep.run_sweep(s, store, jobs=2)
    assert (first.done, first.failed, first.skipped) == (N_SMALL, 0, 0)
    assert len(store.keys()) == N_SMALL and store.keys(sweep="small") == set(first.keys)
    recs = store.records(sweep="small")
    assert {r.adapter for r in recs} == {"numpy", "gtsam"}
    assert all(r.ok and r.reference == "ground-truth" for r in recs)
    # same instance, same numbers: each stored run equals a direct api.run
    from rbench import api

    direct = api.run(s.runs[-1]).record
    stored = [r for r in recs if r.spec_hash == direct.spec_hash]
    assert len(stored) == 1 and stored[0].cost == direct.cost
    assert stored[0].ate_trans_m == direct.ate_trans_m
    again = sweep.run_sweep(s, store, jobs=2)
    assert (again.done, again.skipped) == (0, N_SMALL)
    redo = sweep.run_sweep(s, store, jobs=1, rerun="all")
    assert redo.done == N_SMALL and len(store.keys()) == N_SMALL
    art = store.artifact_dir(first.keys[0])
    assert {"record.json", "trajectory.tum", "weights.csv"} <= {p.name for p in art.iterdir()}


class Hang(Backend):
    """A back-end whose library hangs in its solve (every strategy native)."""

    name = "hang"

    def available(self):
        return Availability(True, "", {"hang": "1"})

    def capabilities(self):
        return Capabilities(strategies={s: Support(NATIVE) for s in STRATEGIES})

    def problem(self, job):
        return _Misbehaving(self.misbehave)

    def misbehave(self):
        time.sleep(3600)


class _Misbehaving(BaseProblem):
    def __init__(self, native):
        self.native = native


class Crash(Hang):
    name = "crash"

    def misbehave(self):
        import faulthandler

        faulthandler.disable()      # a C library's abort, without pytest's dump
        os.abort()


class KillHolder(Hang):
    """Kills the process that forked it (its instance's holder), then hangs."""
    name = "killholder"

    def misbehave(self):
        os.kill(os.getppid(), signal.SIGKILL)
        time.sleep(3600)


@pytest.fixture
def plugins(monkeypatch):
    real = metadata.entry_points
    extra = [metadata.EntryPoint(n, f"{__name__}:{c}", adapter_mod.ENTRY_POINT_GROUP)
             for n, c in (("hang", "Hang"), ("crash", "Crash"), ("killholder", "KillHolder"))]

    def eps(**kw):
        found = real(**kw)
        if kw.get("group") == adapter_mod.ENTRY_POINT_GROUP:
            return list(found) + extra
        return found

    monkeypatch.setattr(metadata, "entry_points", eps)


def test_hang_is_killed_and_crash_is_one_failed_run(tmp_path, plugins):
    text = SMALL.replace('adapters = ["numpy", "gtsam"]', 'adapters = ["hang", "crash", "numpy"]')
    text = text.replace("seeds = 2", "seeds = 1").replace("[0.0, 0.3]", "[0.3]")
    store = Store(tmp_path / "r.sqlite")
    t0 = time.monotonic()
    summary = sweep.run_sweep(sweep.load(cfg(tmp_path, text)), store, jobs=2, timeout_s=3.0)
    assert time.monotonic() - t0 < 600
    by = {}
    for r in store.records():
        by.setdefault(r.adapter, []).append(r)
    assert {r.status for r in by["hang"]} == {"timeout"}
    assert all("killed after 3 s" in r.message for r in by["hang"])
    assert {r.status for r in by["crash"]} == {"failed"}
    assert all("signal 6" in r.message for r in by["crash"])
    assert {r.status for r in by["numpy"]} == {"converged"}
    assert summary.failed == 4 and summary.done == 2


def test_a_lost_holder_fails_its_run_and_the_next_runs_go_on(tmp_path, plugins):
    text = SMALL.replace('adapters = ["numpy", "gtsam"]', 'adapters = ["killholder", "numpy"]')
    text = text.replace("seeds = 2", "seeds = 1").replace("[0.0, 0.3]", "[0.3]")
    store = Store(tmp_path / "r.sqlite")
    summary = sweep.run_sweep(sweep.load(cfg(tmp_path, text)), store, jobs=1, timeout_s=60.0)
    by = {}
    for r in store.records():
        by.setdefault(r.adapter, []).append(r)
    assert {r.status for r in by["killholder"]} == {"failed"}
    assert all("died" in r.message and "killed after" not in r.message
               for r in by["killholder"])
    assert {r.status for r in by["numpy"]} == {"converged"}
    assert (summary.failed, summary.done) == (2, 2)


BIG = SMALL.replace("seeds = 2", "seeds = 6").replace('"synthetic:manhattan2d?n=80&seed=3"',
                                                      '"synthetic:manhattan2d?n=300&seed=3"')


def test_sigkill_then_resume_loses_and_duplicates_nothing(tmp_path):
    path = cfg(tmp_path, BIG)
    total = len(sweep.load(path).runs)
    db = tmp_path / "r.sqlite"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    p = subprocess.Popen([sys.executable, "-m", "rbench.cli", "sweep", path, "--store", str(db),
                          "--jobs", "2"], env=env, stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 600
    while time.monotonic() < deadline:
        if db.exists() and len(Store(db).keys()) >= 4:
            break
        assert p.poll() is None, "the sweep ended before it could be killed"
        time.sleep(0.2)
    p.send_signal(signal.SIGKILL)
    p.wait()
    before = {e.key: e.stored_at_utc for e in Store(db).entries()}
    assert 4 <= len(before) < total
    time.sleep(1.0)     # children die with their parent: nothing is written after the kill
    assert {e.key: e.stored_at_utc for e in Store(db).entries()} == before
    resumed = sweep.run_sweep(sweep.load(path), Store(db), jobs=2)
    assert resumed.skipped == len(before) and resumed.done == total - len(before)
    after = {e.key: e.stored_at_utc for e in Store(db).entries()}
    assert len(after) == total and all(after[k] == v for k, v in before.items())


def _count_row_writes(db):
    """A trigger that logs every write of a ``runs`` row (a put: insert or replace)."""
    import sqlite3

    Store(db).close()
    with sqlite3.connect(db) as c:
        c.execute("CREATE TABLE writes (key TEXT)")
        for op in ("INSERT", "UPDATE"):
            c.execute(f"CREATE TRIGGER log_{op.lower()} AFTER {op} ON runs "
                      "BEGIN INSERT INTO writes VALUES (new.key); END")


def test_two_sweeps_of_one_config_on_one_store_solve_each_run_once(tmp_path):
    """Two sweep processes started together on one store: each run is solved (and
    stored) exactly once, by one of them; both end with every run in their sweep."""
    import re
    import sqlite3

    path, db = cfg(tmp_path, BIG), tmp_path / "r.sqlite"
    total = len(sweep.load(path).runs)
    _count_row_writes(db)
    procs = [subprocess.Popen([sys.executable, "-m", "rbench.cli", "sweep", path, "--store",
                               str(db), "--jobs", "1"], stdout=subprocess.PIPE,
                              stderr=subprocess.DEVNULL, text=True) for _ in range(2)]
    outs = [p.communicate(timeout=900)[0] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outs
    counts = [tuple(int(n) for n in re.search(
        r"(\d+) done, (\d+) failed, 0 unsupported, (\d+) skipped", o).groups()) for o in outs]
    assert all(d + f + sk == total for d, f, sk in counts)
    assert sum(d + f for d, f, _ in counts) == total and all(d > 0 for d, _, _ in counts)
    with sqlite3.connect(db) as c:
        writes = [k for (k,) in c.execute("SELECT key FROM writes")]
        assert c.execute("SELECT count(*) FROM claims").fetchone()[0] == 0
    assert len(writes) == len(set(writes)) == total          # each run stored once
    with Store(db) as st:
        assert st.keys() == st.keys(sweep="small") == set(writes) and st.verify() == []


def test_a_run_claimed_by_a_sweep_that_dies_is_taken_over(tmp_path):
    """A run another live process claimed is left to it; when that process dies while
    this sweep waits for it, this sweep does the run itself."""
    from rbench import api
    from rbench.run.record import environment, run_key

    s = sweep.load(cfg(tmp_path))
    spec = s.runs[0]
    key = run_key(spec.hash, api.build_instance(spec).graph.content_hash(), spec.adapter,
                  environment()["versions"])
    db = tmp_path / "r.sqlite"
    Store(db).close()
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time; from rbench import "
                               "store; print(store.Store(sys.argv[1]).claim(sys.argv[2], 'x'),"
                               " flush=True); time.sleep(600)", str(db), key],
                              stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline() == "claimed\n"
    done_when_waiting = []

    def progress(summary, current):
        if current.startswith("waiting for 1 runs") and holder.poll() is None:
            done_when_waiting.append(summary.done)       # its own runs are done first
            holder.kill()
            holder.wait()

    summary = sweep.run_sweep(s, Store(db), jobs=2, progress=progress)
    assert holder.returncode == -signal.SIGKILL
    assert (summary.done, summary.skipped, summary.by_other) == (N_SMALL, 0, 0)
    assert Store(db).keys(sweep="small") == set(summary.keys) and key in summary.keys
    assert done_when_waiting == [N_SMALL - 1]


@pytest.mark.slow
def test_dask_local_cluster_gives_the_same_results(tmp_path):
    from distributed import LocalCluster

    s = sweep.load(cfg(tmp_path))
    local = Store(tmp_path / "local.sqlite")
    sweep.run_sweep(s, local, jobs=2)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster:
        remote = Store(tmp_path / "dask.sqlite")
        summary = sweep.run_sweep(s, remote, scheduler=cluster.scheduler_address)
    assert summary.done == N_SMALL
    a = {r.spec_hash: r for r in local.records()}
    b = {r.spec_hash: r for r in remote.records()}
    assert set(a) == set(b) and local.keys() == remote.keys()
    for h in a:
        assert (a[h].status, a[h].cost, a[h].ate_trans_m) == (b[h].status, b[h].cost,
                                                              b[h].ate_trans_m)


def test_cli_dry_run_then_run(tmp_path):
    from click.testing import CliRunner

    from rbench.cli import main

    path, db = cfg(tmp_path), str(tmp_path / "r.sqlite")
    r = CliRunner().invoke(main, ["sweep", path, "--store", db, "--dry-run"])
    assert r.exit_code == 0, r.output
    assert f"{N_SMALL} runs" in r.output and "to run: 12" in r.output
    assert "numpy (6), gtsam (6)" in r.output
    r = CliRunner().invoke(main, ["sweep", path, "--store", db, "--jobs", "2"])
    assert r.exit_code == 0, r.output
    assert f"{N_SMALL} done, 0 failed" in r.output and "rbench results list --sweep small" in r.output
    r = CliRunner().invoke(main, ["sweep", path, "--store", db, "--dry-run"])
    assert "stored already: 12; to run: 0" in r.output
    r = CliRunner().invoke(main, ["sweep", path, "--store", db, "--jobs", "0"])
    assert r.exit_code == 1 and "--jobs must be >= 1" in r.output
    r = CliRunner().invoke(main, ["sweep", path, "--store", db, "--threads", "0"])
    assert r.exit_code == 1 and "--threads must be >= 1" in r.output
    # --threads sets each run's BLAS / OpenMP limit (default 1)
    r = CliRunner().invoke(main, ["sweep", path, "--store", db, "--rerun", "all", "--jobs",
                                  "2", "--threads", "1"])
    assert r.exit_code == 0, r.output
    from rbench.store import Store

    assert {rec.blas_threads for rec in Store(db).records()} == {1}


def test_results_do_not_depend_on_jobs(tmp_path):
    """One BLAS thread per run by default: --jobs 1 and --jobs 2 store the same numbers
    (they used to differ in the last digits: 2 threads per run with --jobs 1)."""
    from click.testing import CliRunner

    from rbench.cli import main
    from rbench.store import Store

    path, fields = cfg(tmp_path), ("status", "iterations", "cost", "ate_trans_m",
                                   "ate_rot_deg", "precision", "recall")
    got = []
    for jobs in ("1", "2"):
        db = str(tmp_path / f"j{jobs}.sqlite")
        r = CliRunner().invoke(main, ["sweep", path, "--store", db, "--jobs", jobs])
        assert r.exit_code == 0, r.output
        with Store(db) as s:
            recs = s.records()
            assert {rec.blas_threads for rec in recs} == {1}
            got.append(sorted((rec.spec_hash, *(getattr(rec, f) for f in fields))
                              for rec in recs))
    assert got[0] == got[1] and len(got[0]) == N_SMALL


def test_a_sweep_none_of_whose_runs_succeeded_exits_3_with_the_failures(tmp_path, plugins):
    """Every run crashed or timed out: exit 3 and the failures counted by status with the
    first messages (it used to exit 0); once a run of the sweep succeeds, exit 0."""
    from click.testing import CliRunner

    from rbench.cli import main

    text = SMALL.replace('adapters = ["numpy", "gtsam"]', 'adapters = ["crash", "hang"]')
    text = text.replace("seeds = 2", "seeds = 1").replace("[0.0, 0.3]", "[0.3]")
    text = text.replace('[[methods]]\nname = "gnc-tls"\n', "")
    db = str(tmp_path / "r.sqlite")
    r = CliRunner().invoke(main, ["sweep", cfg(tmp_path, text), "--store", db, "--timeout", "2"])
    assert r.exit_code == 3, r.output
    head = next(line for line in r.output.splitlines() if "no run succeeded" in line)
    assert head.startswith("rbench: sweep small: no run succeeded: ")
    assert set(head.split(": ")[-1].split(", ")) == {"1 failed", "1 timeout"}
    assert "cauchy on crash" in r.output and "signal 6" in r.output
    assert "cauchy on hang" in r.output and "killed after 2 s" in r.output
    assert "Traceback" not in r.output
    text = text.replace('adapters = ["crash", "hang"]', 'adapters = ["crash", "numpy"]')
    r = CliRunner().invoke(main, ["sweep", cfg(tmp_path, text), "--store", db])
    assert r.exit_code == 0, r.output
    assert "1 done, 0 failed, 0 unsupported, 1 skipped" in r.output
    assert "no run succeeded" not in r.output

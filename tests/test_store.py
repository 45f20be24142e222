"""The result store: round trip, keys and filters, artifacts, migrations, parallel writers
and writers killed mid-write."""
import json
import multiprocessing
import os
import shutil
import signal
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest

from rbench import api, store
from rbench.run import record
from rbench.graph.outliers import OutlierSpec
from rbench.store import Store, StoreError

ROOT = Path(__file__).resolve().parents[1]
SPEC = api.RunSpec(dataset="synthetic:manhattan2d?n=100&seed=1",
                   outliers=OutlierSpec(ratio=0.1, seed=0))


@pytest.fixture(scope="module")
def outcome():
    return api.run(SPEC)


@pytest.fixture(scope="module")
def rec(outcome):
    return outcome.record


@pytest.fixture(scope="module")
def old_rec(rec):
    """``rec`` as a store of record version <= 3 holds it: no objective diagnostic."""
    return rec.replace(objective_answer=None, objective_reference=None)


def variant(rec: record.RunRecord, i: int, **changes) -> record.RunRecord:
    """Another run (another spec, hence another key) with the same numbers."""
    spec = {**rec.spec, "options": {**rec.spec["options"], "max_iterations": 1000 + i}}
    return rec.replace(spec=spec, spec_hash=record.spec_hash(spec), **changes)


def odd_records(rec):
    """Records with None metrics, a failed and a timed-out run, warnings, nested extras."""
    none = {f: None for f in ("ate_trans_m", "ate_rot_deg", "ate_trans_max_m", "rpe_trans_m",
                              "rpe_rot_deg", "precision", "recall", "f1", "tp", "fp", "fn",
                              "tn", "outliers", "reference_ok", "cost", "iterations")}
    return [
        rec,
        variant(rec, 1, **none, labels="none", reference="none"),
        variant(rec, 2, **none, status="failed", message="RuntimeError: boom\nline 2",
                solver_time_s=None),
        variant(rec, 3, status="timeout", reference_ok=False,
                warnings=("reference not sound: x", "ünïcode ✓")),
        variant(rec, 4, extra={"nested": {"a": [1, 2.5, None]}, "flag": True, "s": "x"},
                versions={}, rbench_commit=None),
        variant(rec, 5, cost=0.0, recall=1.0, tp=0, reference_ok=False, dim=3),
    ]


@pytest.fixture
def st(tmp_path):
    with Store(tmp_path / "res" / "rbench.sqlite") as s:
        yield s


# ------------------------------------------------------------------------------ round trip
def test_open_creates_wal_database_at_the_current_version(tmp_path):
    path = tmp_path / "a" / "b" / "rbench.sqlite"
    with Store(path) as s:
        assert path.is_file() and s.user_version == store.schema_version() == 8
        assert s._conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        assert s._conn.execute("PRAGMA busy_timeout").fetchone()[0] >= 5000
        cols = store._table_columns(s._conn, "runs")
    assert cols == ["key", *record.field_names(), "record_json", "artifact_names",
                    "stored_at_utc", "artifact_folder"]
    assert store.DEFAULT_PATH == Path("results/rbench.sqlite")
    with pytest.raises(StoreError, match=f"no result store at {tmp_path / 'nope.sqlite'}"):
        Store(tmp_path / "nope.sqlite", create=False)


def test_round_trip_and_columns(st, rec):
    recs = odd_records(rec)
    keys = [st.put(r) for r in recs]
    assert keys == [record.record_key(r) for r in recs] and len(set(keys)) == len(recs)
    assert len(st) == len(recs)
    for k, r in zip(keys, recs):
        assert st.has(k) and st.get(k) == r
    assert st.records() == recs
    # the columns hold the record's values with their types (JSON text for dicts/tuples)
    kinds = store.record_columns()
    conn = sqlite3.connect(st.path)
    conn.row_factory = sqlite3.Row
    rows = {r["key"]: r for r in conn.execute("SELECT * FROM runs")}
    for k, r in zip(keys, recs):
        d = r.to_dict()
        for name, kind in kinds.items():
            assert store._python_value(kind, rows[k][name]) == d[name], name
        assert json.loads(rows[k]["record_json"]) == d
    assert tuple(conn.execute("SELECT typeof(iterations), typeof(cost), typeof(spec) FROM "
                              "runs WHERE key = ?", (keys[0],)).fetchone()) == \
        ("integer", "real", "text")
    conn.close()
    assert {"spec": "json", "versions": "json", "warnings": "json", "extra": "json",
            "reference_ok": "bool", "cost": "REAL", "poses": "INTEGER",
            "status": "TEXT"}.items() <= kinds.items()


def test_non_finite_numbers_are_stored_as_null(st, rec):
    k = st.put(rec.replace(cost=float("nan"), ate_trans_m=float("inf")))
    back = st.get(k)
    assert back.cost is None and back.ate_trans_m is None
    assert back == rec.replace(cost=None, ate_trans_m=None)


def test_reput_replaces_and_keeps_sweeps(st, rec):
    k = st.put(rec, sweep="s1")
    t0 = st.entry(k).stored_at_utc
    assert st.put(rec.replace(status="failed", message="rerun"), key=k, sweep="s2") == k
    assert len(st) == 1 and st.get(k).message == "rerun"
    e = st.entry(k)
    assert e.sweeps == ("s1", "s2") and e.stored_at_utc >= t0
    st.add_to_sweep(k, "s3")
    st.add_to_sweep(k, "s3")
    assert st.sweeps() == {"s1": 1, "s2": 1, "s3": 1}
    with pytest.raises(StoreError, match="no run"):
        st.add_to_sweep("0" * 64, "s3")


def test_keys_and_filters(st, rec):
    recs = [variant(rec, i, method=m, adapter=a, status=s, dataset=d)
            for i, (m, a, s, d) in enumerate([("l2", "numpy", "converged", "d1"),
                                              ("huber", "numpy", "failed", "d1"),
                                              ("huber", "gtsam", "timeout", "d2"),
                                              ("cauchy", "g2o", "skipped", "d2")])]
    keys = [st.put(r, sweep="even" if i % 2 == 0 else "odd") for i, r in enumerate(recs)]
    st.add_to_sweep(keys[1], "even")
    assert st.keys() == set(keys)
    assert st.keys("odd") == {keys[1], keys[3]}
    assert st.keys(sweep="even") == {keys[0], keys[1], keys[2]}
    assert st.keys(status="failed") == {keys[1]}
    assert st.keys("odd", status=["failed", "skipped"]) == {keys[1], keys[3]}
    assert st.keys(sweep="nope") == set()
    assert st.records(method="huber") == recs[1:3]
    assert st.records(adapter=["gtsam", "g2o"], dataset="d2") == recs[2:]
    assert st.records(sweep=["odd", "even"], status="converged") == recs[:1]
    df = st.dataframe(method=["huber", "cauchy"], sweep="even")
    assert list(df["key"]) == keys[1:3] and list(df["status"]) == ["failed", "timeout"]
    assert list(df.columns) == ["key", *record.field_names(), "artifact_names",
                                "stored_at_utc"]
    assert str(df["poses"].dtype) == "Int64" and str(df["reference_ok"].dtype) == "boolean"
    assert len(st.dataframe(status="nope")) == 0
    assert list(st.dataframe(status="nope").columns) == list(df.columns)
    with pytest.raises(TypeError, match="unknown filter"):
        st.keys(kernel="l2")


def test_get_by_unique_prefix(st, rec):
    recs = [variant(rec, i) for i in range(40)]
    keys = [st.put(r) for r in recs]
    k = keys[7]
    unique = next(k[:n] for n in range(1, 65) if sum(x.startswith(k[:n]) for x in keys) == 1)
    assert st.get(unique) == recs[7] and st.get(k) == recs[7]
    firsts = [x[0] for x in keys]
    shared = next(c for c in firsts if firsts.count(c) > 1)     # 40 keys, 16 hex digits
    with pytest.raises(StoreError, match="ambiguous key prefix"):
        st.get(shared)
    with pytest.raises(StoreError, match="no run 'zz'"):
        st.get("zz")
    with pytest.raises(StoreError, match="no run"):
        st.get("")


# ------------------------------------------------------------------------------ artifacts
def test_artifacts_written_atomically_and_replaced(st, outcome):
    files = {k: v.encode() for k, v in api.artifacts(outcome).items()}
    assert {"record.json", "trajectory.g2o", "trajectory.tum", "reference.tum",
            "weights.csv", "iterations.csv"} <= set(files)
    log = files["iterations.csv"].decode().splitlines()
    assert log[0].startswith("iteration,cost,") and len(log) == len(outcome.result.log) + 1
    k = st.put(outcome.record, artifacts=files)
    d = st.artifact_dir(k)
    assert d.parent == st.path.parent / "artifacts" and d.name.startswith(f"{k}.")
    assert {p.name: p.read_bytes() for p in d.iterdir()} == files
    assert st.entry(k).artifact_names == tuple(sorted(files))
    # a re-put replaces the folder (a new one), text artifacts are UTF-8
    st.put(outcome.record, artifacts={"note.txt": "ré-run\n", "raw.bin": b"\0\1"})
    d2 = st.artifact_dir(k)
    assert not d.exists() and sorted(p.name for p in d2.iterdir()) == ["note.txt", "raw.bin"]
    assert (d2 / "note.txt").read_text(encoding="utf-8") == "ré-run\n"
    # a re-put without artifacts removes them; nothing temporary is left behind
    st.put(outcome.record)
    assert not d2.exists() and st.entry(k).artifact_names == ()
    assert not st.artifact_dir(k).exists()
    assert list((st.path.parent / "artifacts").iterdir()) == []
    assert st._conn.execute("SELECT count(*) FROM loose_folders").fetchone()[0] == 0
    assert st.verify() == []


def test_failed_put_keeps_old_row_and_files(st, rec):
    k = st.put(rec, artifacts={"a.txt": "old"})
    bad = rec.replace(dim="not an int")      # STRICT table: the INSERT fails
    with pytest.raises(sqlite3.IntegrityError):
        st.put(bad, key=k, artifacts={"a.txt": "new"})
    assert st.get(k) == rec and (st.artifact_dir(k) / "a.txt").read_text() == "old"
    assert [p.name for p in (st.path.parent / "artifacts").iterdir()] == \
        [st.artifact_dir(k).name]
    for name in ("../x", ".hidden", "a/b", ""):
        with pytest.raises(StoreError, match="invalid artifact name"):
            st.put(rec, artifacts={name: "x"})
    with pytest.raises(StoreError, match="invalid run key"):
        st.put(rec, key="../escape")
    assert st.get(k) == rec and st.verify() == []


# ------------------------------------------------------------------------------ migrations
def test_newer_schema_is_a_clear_error(tmp_path):
    path = tmp_path / "rbench.sqlite"
    Store(path).close()
    with sqlite3.connect(path) as c:
        c.execute("PRAGMA user_version = 99")
    with pytest.raises(StoreError, match=f"{path}: schema version 99 is newer"):
        Store(path)


def test_other_files_are_not_stores(tmp_path):
    (tmp_path / "text.sqlite").write_text("not a database, " * 100)
    with pytest.raises(StoreError, match="text.sqlite: not a result store"):
        Store(tmp_path / "text.sqlite")
    with sqlite3.connect(tmp_path / "other.sqlite") as c:
        c.execute("CREATE TABLE t (x)")
    with pytest.raises(StoreError, match="other.sqlite: not a result store"):
        Store(tmp_path / "other.sqlite")


def _older_store(path, rec, drop=("ate_trans_m", "warnings", "reference_ok")):
    """A store as an older rbench left it: records in, some record columns missing."""
    with Store(path) as s:
        keys = [s.put(r) for r in odd_records(rec)]
    with sqlite3.connect(path) as c:
        for col in drop:
            c.execute(f"ALTER TABLE runs DROP COLUMN {col}")
    return keys


def test_migration_adds_missing_columns_from_record_json(tmp_path, rec, monkeypatch):
    path = tmp_path / "rbench.sqlite"
    keys = _older_store(path, rec)
    n = store.schema_version()
    with pytest.raises(StoreError, match="fields reference_ok, ate_trans_m, warnings have "
                                         f"no column at schema version {n}: add a migration"):
        Store(path)
    # the step a new record field needs: a migrate_to_N+1 that adds its column
    monkeypatch.setattr(store, "MIGRATIONS", store.MIGRATIONS + [store._add_record_columns])
    with Store(path) as s:
        assert s.user_version == n + 1
        assert store._table_columns(s._conn, "runs")[-3:] == ["reference_ok", "ate_trans_m",
                                                            "warnings"]
        recs = odd_records(rec)
        assert [s.get(k) for k in keys] == recs
        got = {k: (a, w, ok) for k, a, w, ok in s._conn.execute(
            "SELECT key, ate_trans_m, warnings, reference_ok FROM runs")}
        for k, r in zip(keys, recs):
            d = r.to_dict()
            assert got[k] == (d["ate_trans_m"], record.canonical_json(d["warnings"]),
                              store._column_value("bool", d["reference_ok"]))
        assert s.records(status="timeout") == [recs[3]]
    with Store(path) as s:                     # migrated once
        assert s.user_version == n + 1


def test_a_schema_2_store_gains_the_start_columns(tmp_path, rec):
    """rbench before --init (schema 2) had no init_* / initial_ate_* columns: opening its
    store adds them, filled from each record's JSON (null where the record lacks them)."""
    path = tmp_path / "rbench.sqlite"
    cols = ("init_time_s", "init_ate_trans_m", "init_ate_rot_deg",
            "init_true_loops_over_gate", "init_outliers_over_gate")
    keys = _older_store(path, rec, drop=cols)
    with sqlite3.connect(path) as c:
        c.execute("PRAGMA user_version = 2")
    with Store(path) as s:
        assert s.user_version == store.schema_version()
        assert set(cols) <= set(store._table_columns(s._conn, "runs"))
        assert [s.get(k) for k in keys] == odd_records(rec)
        got = s._conn.execute(f"SELECT {', '.join(cols)} FROM runs WHERE key = ?",
                              (keys[0],)).fetchone()
        want = odd_records(rec)[0]
        assert list(got) == [getattr(want, c) for c in cols]


def test_a_schema_4_store_gains_blas_threads_from_extra(tmp_path, rec):
    """Before schema 5 a sweep run's BLAS threads sat in ``extra.blas_threads``: the
    migration moves them into the new column (null where a record had none)."""
    path = tmp_path / "rbench.sqlite"
    with Store(path) as s:
        k1 = s.put(rec.replace(extra={"blas_threads": 2}), key="a" * 64)
        k2 = s.put(rec, key="b" * 64)
    with sqlite3.connect(path) as c:
        c.execute("ALTER TABLE runs DROP COLUMN blas_threads")
        c.execute("UPDATE runs SET record_json = json_remove(record_json, '$.blas_threads')")
        c.execute("PRAGMA user_version = 4")
    with Store(path) as s:
        assert s.user_version == store.schema_version() == 8
        got = dict(s._conn.execute("SELECT key, blas_threads FROM runs"))
        assert got == {k1: 2, k2: None}


#: record version 4's objective diagnostic (absent from older stores)
OBJECTIVE = ("objective_answer", "objective_reference")


def _schema_6_store(path, recs, version=6, record_version=2):
    """A store as schema 6 left it (``version``: the older one it claims to be):
    record version 2, without ``outlier_ratio`` in its columns and its records' JSON."""
    with Store(path) as s:
        keys = [s.put(r, sweep="old") for r in recs]
    later = ("outlier_ratio", *OBJECTIVE)            # fields added after record version 2
    with sqlite3.connect(path) as c:
        for col in later:
            c.execute(f"ALTER TABLE runs DROP COLUMN {col}")
        c.execute(f"UPDATE runs SET record_version = {record_version}")
        for key, text in c.execute("SELECT key, record_json FROM runs").fetchall():
            d = {k: v for k, v in json.loads(text).items() if k not in later}
            c.execute("UPDATE runs SET record_json = ? WHERE key = ?",
                      (record.canonical_json({**d, "record_version": record_version}), key))
        c.execute(f"PRAGMA user_version = {version}")
    return keys


def test_a_schema_6_store_gains_outlier_ratio_from_the_counts(tmp_path, old_rec):
    rec = old_rec
    """Record version 3 added ``outlier_ratio`` (R = outliers / loop closures): a
    read-only open of a schema-6 store computes it from the counts; a writable open adds
    the column and the JSON field (null for an unlabelled run, never 0), keys unchanged."""
    path = tmp_path / "rbench.sqlite"
    recs = [rec, variant(rec, 1, outliers=None, labels="none"),
            variant(rec, 2, outliers=0, loop_closures=0)]
    want = [rec.outliers / rec.loop_closures, None, None]
    assert [r.outlier_ratio for r in recs] == want and 0 < want[0] < 1
    keys = _schema_6_store(path, recs)
    assert keys == [record.record_key(r) for r in recs]
    before = path.read_bytes()
    with Store(path, readonly=True) as s:
        assert s.user_version == 6 and s.records() == recs
        col = s.dataframe()["outlier_ratio"]
        assert col[0] == want[0] and col[1:].isna().all()
    assert path.read_bytes() == before
    with Store(path) as s:
        assert s.user_version == store.schema_version() == 8
        assert s.keys(sweep="old") == set(keys) and [s.get(k) for k in keys] == recs
        got = dict((k, (r, v, json.loads(j))) for k, r, v, j in s._conn.execute(
            "SELECT key, outlier_ratio, record_version, record_json FROM runs"))
        for k, r, w in zip(keys, recs, want):
            assert got[k][:2] == (w, 4) and got[k][2] == r.to_dict()
            assert got[k][2]["outlier_ratio"] == w


def _schema_5_store(path, recs, version=5, drop=()):
    """A store as schema 5 left it (``version``: an older one, without the columns
    ``drop``): record version 1, whose ``initial_guess`` and ``initial_ate_*`` are
    ``init`` and ``init_ate_*`` now, in its columns and its records' JSON; no
    ``outlier_ratio`` (:func:`_schema_6_store`)."""
    keys = _schema_6_store(path, recs, version, record_version=1)
    renamed = record.RENAMED[2]
    with sqlite3.connect(path) as c:
        for old, new in renamed.items():
            c.execute(f"ALTER TABLE runs RENAME COLUMN {new} TO {old}")
        for key, text in c.execute("SELECT key, record_json FROM runs").fetchall():
            d = {next((o for o, n in renamed.items() if n == k), k): v
                 for k, v in json.loads(text).items()}
            c.execute("UPDATE runs SET record_json = ? WHERE key = ?",
                      (record.canonical_json(d), key))
        for col in drop:
            c.execute(f"ALTER TABLE runs DROP COLUMN {col}")
        c.execute(f"PRAGMA user_version = {version}")
    return keys


def test_a_schema_5_store_reads_initial_guess_as_init_and_keeps_its_keys(tmp_path, old_rec):
    rec = old_rec
    """Record version 2 renamed ``initial_guess`` to ``init`` (and ``initial_ate_*`` to
    ``init_ate_*``): a read-only open reads a schema-5 store under the new names as it is;
    a writable open migrates it (columns and JSON), with the same keys and records."""
    path = tmp_path / "rbench.sqlite"
    recs = [variant(rec, i, init=init) for i, init in enumerate(("file", "chordal"))]
    keys = _schema_5_store(path, recs)
    assert keys == [record.record_key(r) for r in recs]
    before = path.read_bytes()
    with Store(path, readonly=True) as s:
        assert s.user_version == 5 and s.records() == recs
        df = s.dataframe()
        assert list(df["init"]) == ["file", "chordal"]
        assert list(df["init_ate_trans_m"]) == [r.init_ate_trans_m for r in recs]
    assert path.read_bytes() == before
    with Store(path) as s:
        assert s.user_version == store.schema_version() == 8
        cols = store._table_columns(s._conn, "runs")
        assert {"init", "init_ate_trans_m", "init_ate_rot_deg"} <= set(cols)
        assert not {"initial_guess", "initial_ate_trans_m", "initial_ate_rot_deg"} & set(cols)
        assert cols[-3:] == ["outlier_ratio", *OBJECTIVE]   # steps 7 and 8 appended them
        assert cols[:-7] == ["key", *(n for n in record.field_names()
                                      if n not in ("outlier_ratio", *OBJECTIVE))]
        # the renames kept their places
        assert s.keys(sweep="old") == set(keys) and [s.get(k) for k in keys] == recs
        got = s._conn.execute("SELECT init, init_ate_trans_m, record_version, record_json "
                              "FROM runs ORDER BY init DESC").fetchall()
        assert [g[:3] for g in got] == [("file", recs[0].init_ate_trans_m, 4),
                                        ("chordal", recs[1].init_ate_trans_m, 4)]
        assert [json.loads(g[3]) for g in got] == [r.to_dict() for r in recs]
        assert s.records(sweep="old") == recs


def test_a_schema_2_store_with_the_old_names_migrates_to_the_new(tmp_path, old_rec):
    rec = old_rec
    """Before schema 3 the start's columns did not exist: step 3 adds them under their
    current names (empty for the renamed ones), step 6 fills them from the renamed JSON."""
    path = tmp_path / "rbench.sqlite"
    keys = _schema_5_store(path, [rec], version=2,
                           drop=("initial_ate_trans_m", "initial_ate_rot_deg", "init_time_s"))
    with Store(path) as s:
        assert s.get(keys[0]) == rec and s.user_version == 8
        got = s._conn.execute("SELECT init, init_ate_trans_m, init_time_s FROM runs").fetchone()
        assert got == (rec.init, rec.init_ate_trans_m, rec.init_time_s)
        assert "initial_ate_trans_m" not in store._table_columns(s._conn, "runs")


def test_migrations_run_from_version_0_and_roll_back_on_failure(tmp_path, monkeypatch):
    path = tmp_path / "rbench.sqlite"

    def broken(conn):
        conn.execute("CREATE TABLE half (x)")
        raise RuntimeError("migration bug")

    monkeypatch.setattr(store, "MIGRATIONS", [store.migrate_to_1, broken])
    with pytest.raises(RuntimeError, match="migration bug"):
        Store(path)
    with sqlite3.connect(path) as c:         # step 1 committed, step 2 rolled back
        assert c.execute("PRAGMA user_version").fetchone()[0] == 1
        tables = {t for (t,) in c.execute("SELECT name FROM sqlite_master WHERE type='table'")}
    assert tables == {"runs", "sweep_runs"}
    monkeypatch.setattr(store, "MIGRATIONS", [store.migrate_to_1])
    with Store(path) as s:
        assert s.user_version == 1 and len(s) == 0


# ------------------------------------------------------------------------------ concurrency
N_PROCS, N_RECORDS = 4, 12


def _writer(path_or_store, rec, worker, barrier, errors):
    try:
        with (path_or_store if isinstance(path_or_store, Store) else Store(path_or_store)) as s:
            barrier.wait(timeout=120)
            for j in range(N_RECORDS):
                i = 1000 * worker + j
                s.put(variant(rec, i), sweep=f"w{worker}",
                      artifacts={"trajectory.tum": f"{i}\n" * 50, "weights.csv": b"x" * 4096})
                s.add_to_sweep(record.record_key(variant(rec, i)), "all")
    except BaseException as exc:  # reported to the parent
        errors.put(f"worker {worker}: {type(exc).__name__}: {exc}")
        raise


def test_parallel_writers(tmp_path, rec):
    """N processes put M records each at once: half open the store themselves (creating
    it at the same time), half use a Store the parent opened (reopened after the fork)."""
    path = tmp_path / "shared" / "rbench.sqlite"
    ctx = multiprocessing.get_context("fork")
    barrier, errors = ctx.Barrier(N_PROCS), ctx.Queue()
    procs = [ctx.Process(target=_writer, args=(path, rec, w, barrier, errors))
             for w in range(0, N_PROCS, 2)]
    for p in procs:
        p.start()
    inherited = Store(path)
    procs += [ctx.Process(target=_writer, args=(inherited, rec, w, barrier, errors))
              for w in range(1, N_PROCS, 2)]
    for p in procs[N_PROCS // 2:]:
        p.start()
    for p in procs:
        p.join(timeout=300)
    assert len(inherited) == N_PROCS * N_RECORDS        # the parent's connection still works
    inherited.close()
    problems = []
    while not errors.empty():
        problems.append(errors.get())
    assert problems == [] and [p.exitcode for p in procs] == [0] * N_PROCS
    with Store(path) as s:
        assert len(s) == N_PROCS * N_RECORDS
        expected = {record.record_key(variant(rec, 1000 * w + j))
                    for w in range(N_PROCS) for j in range(N_RECORDS)}
        assert s.keys() == expected == s.keys(sweep="all")
        assert s.sweeps() == {"all": N_PROCS * N_RECORDS,
                              **{f"w{w}": N_RECORDS for w in range(N_PROCS)}}
        assert s.verify() == []
        assert all(s.get(k).spec["options"]["max_iterations"] >= 1000 for k in expected)


_SCRIPT = """
import json, sys, time
from rbench import store
from rbench.run import record
rec = record.RunRecord.from_dict(json.load(open(sys.argv[2])))
s = store.Store(sys.argv[1])
if sys.argv[3] == "inside":          # hold a write transaction with a half-written row
    with s._write() as c:
        c.execute("INSERT INTO runs (key, record_json, stored_at_utc) "
                  "VALUES ('partial', '{}', 'x')")
        print("inside", flush=True)
        time.sleep(600)
else:                                # write as fast as possible until killed
    for i in range(100000):
        spec = {**rec.spec, "seed": i}
        s.put(rec.replace(spec=spec, spec_hash=record.spec_hash(spec)),
              artifacts={"trajectory.tum": "x" * 20000, "weights.csv": str(i)})
        print(i, flush=True)
"""


def _start_writer(tmp_path, rec, mode):
    path = tmp_path / "rbench.sqlite"
    Store(path).close()
    (tmp_path / "rec.json").write_text(json.dumps(rec.to_dict()))
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get(
        "PYTHONPATH", "")]))
    proc = subprocess.Popen([sys.executable, "-c", _SCRIPT, str(path),
                             str(tmp_path / "rec.json"), mode],
                            stdout=subprocess.PIPE, text=True, env=env)
    return path, proc


def _kill_after(proc, lines: int) -> None:
    for _ in range(lines):
        assert proc.stdout.readline(), "the writer died before it was killed"
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=60)
    proc.stdout.close()
    assert proc.returncode == -signal.SIGKILL


def test_writer_killed_inside_a_transaction(tmp_path, rec):
    path, proc = _start_writer(tmp_path, rec, "inside")
    _kill_after(proc, 1)
    with Store(path, timeout_s=60) as s:
        assert not s.has("partial") and len(s) == 0     # rolled back by WAL recovery
        k = s.put(rec)                                  # and the write lock is free
        assert s.keys() == {k} and s.verify() == []


def test_writer_killed_while_writing(tmp_path, rec):
    path, proc = _start_writer(tmp_path, rec, "loop")
    _kill_after(proc, 8)
    with Store(path, timeout_s=60) as s:
        assert s.verify() == []
        n = len(s)
        assert n >= 8
        for e in s.entries():
            assert e.record.status == rec.status
            assert sorted(p.name for p in s.artifact_dir(e.key).iterdir()) == \
                ["trajectory.tum", "weights.csv"]
        s.put(rec)
        assert len(s) == n + 1


# ------------------------------------------------------------------------------ killed puts
_PUT_SCRIPT = """
import json, os, signal, sys
from rbench import store
from rbench.run import record
path, rec_json, step, action, files = sys.argv[1:6]
rec = record.RunRecord.from_dict(json.load(open(rec_json)))

def hook(name):                       # the test seam: SIGKILL (or pause) at one step
    if name != step:
        return
    if action == "kill":
        os.kill(os.getpid(), signal.SIGKILL)
    print("paused", flush=True)
    sys.stdin.readline()

store._step = hook
s = store.Store(path)
s.put(rec.replace(message="new"), artifacts=json.loads(files) or None)
print("done", flush=True)
"""
OLD_FILES = {"a.txt": "old", "only-old.txt": "o"}
NEW_FILES = {"a.txt": "new", "b.txt": "n"}
BEFORE_COMMIT = ("reserved", "writing", "written", "inserted")


def _put_in_child(tmp_path, rec, step, action, files, **popen):
    (tmp_path / "rec.json").write_text(json.dumps(rec.to_dict()))
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get(
        "PYTHONPATH", "")]))
    return subprocess.Popen([sys.executable, "-c", _PUT_SCRIPT, str(tmp_path / "rbench.sqlite"),
                             str(tmp_path / "rec.json"), step, action, json.dumps(files)],
                            env=env, text=True, **popen)


def _pair(s, key):
    """``(message, {file: text})`` of the stored run: which put's record and files."""
    e = s.entry(key)
    d = s.artifact_dir(key)
    files = {p.name: p.read_text() for p in d.iterdir()} if d.exists() else {}
    return e.record.message, files


@pytest.mark.parametrize("step,files", [(s, NEW_FILES) for s in (
    *BEFORE_COMMIT, "committed", "discarded")] + [("inserted", {}), ("committed", {}),
                                                    ("discarded", {})])
def test_reput_killed_at_each_step_keeps_record_and_files_paired(tmp_path, rec, step, files):
    """SIGKILL at every step of a re-put (``--rerun``): the reopened store holds the old
    record with the old files (killed before the commit) or the new with the new (after),
    never a mix, and nothing but the row's folder is left."""
    path = tmp_path / "rbench.sqlite"
    with Store(path) as s:
        k = s.put(rec.replace(message="old"), artifacts=OLD_FILES)
    proc = _put_in_child(tmp_path, rec, step, "kill", files)
    assert proc.wait(timeout=120) == -signal.SIGKILL        # it reached the step
    with Store(path) as s:
        assert s.verify() == []
        want = ("old", OLD_FILES) if step in BEFORE_COMMIT else ("new", files)
        assert _pair(s, k) == want
        left = sorted(p.name for p in (tmp_path / "artifacts").iterdir())
        assert left == ([s.artifact_dir(k).name] if want[1] else [])
        assert s._conn.execute("SELECT count(*) FROM loose_folders").fetchone()[0] == 0


def test_first_put_killed_before_its_commit_leaves_nothing(tmp_path, rec):
    Store(tmp_path / "rbench.sqlite").close()
    proc = _put_in_child(tmp_path, rec, "inserted", "kill", NEW_FILES)
    assert proc.wait(timeout=120) == -signal.SIGKILL
    with Store(tmp_path / "rbench.sqlite") as s:
        assert len(s) == 0 and s.verify() == []
        assert list((tmp_path / "artifacts").iterdir()) == []


def test_garbage_collection_spares_a_live_writers_folder(tmp_path, rec):
    """Another process's open collects garbage while a put has written its files but not
    committed: its folder stays, and the put then commits the new pair."""
    path = tmp_path / "rbench.sqlite"
    with Store(path) as s:
        k = s.put(rec.replace(message="old"), artifacts=OLD_FILES)
    proc = _put_in_child(tmp_path, rec, "written", "pause", NEW_FILES,
                         stdin=subprocess.PIPE, stdout=subprocess.PIPE)
    assert proc.stdout.readline() == "paused\n"
    with Store(path) as s:                               # collects garbage: none yet
        assert s.collect_garbage() == 0 and len(list((tmp_path / "artifacts").iterdir())) == 2
        assert _pair(s, k) == ("old", OLD_FILES)
        proc.stdin.write("\n")
        proc.stdin.flush()
        assert proc.stdout.readline() == "done\n" and proc.wait(timeout=60) == 0
        assert _pair(s, k) == ("new", NEW_FILES) and s.verify() == []
        assert len(list((tmp_path / "artifacts").iterdir())) == 1


def _schema_3_store(path, rec, n):
    """A store as schema 3 left it: runs with files in ``artifacts/<key>/`` (each with
    its ``record.json``), no artifact_folder column, no loose_folders nor claims."""
    recs = [variant(rec, i, message=f"run {i}") for i in range(n)]
    with Store(path) as s:
        keys = [s.put(r, artifacts={"record.json": json.dumps(r.to_dict()), "x.txt": str(i)})
                for i, r in enumerate(recs)]
        for k in keys:
            s.artifact_dir(k).rename(path.parent / "artifacts" / k)
    with sqlite3.connect(path) as c:
        c.execute("ALTER TABLE runs DROP COLUMN artifact_folder")
        c.execute("DROP TABLE loose_folders")
        c.execute("DROP TABLE claims")
        c.execute("PRAGMA user_version = 3")
    return recs, keys


def test_read_only_open_reads_a_schema_3_store_as_it_is(tmp_path, rec):
    path = tmp_path / "rbench.sqlite"
    recs, keys = _schema_3_store(path, rec, 2)
    before = path.read_bytes()
    with Store(path, readonly=True) as s:
        assert s.user_version == 3 and s.records() == recs
        assert s.artifact_dir(keys[0]) == tmp_path / "artifacts" / keys[0]
        assert s.verify() == [] and len(s.dataframe()) == 2
        with pytest.raises(StoreError, match="opened read-only"):
            s.put(rec)
    assert path.read_bytes() == before


def test_a_schema_3_store_gains_per_put_folders_and_its_killed_reputs_are_repaired(
        tmp_path, rec):
    """Schema 3's re-put left, when killed, the row's files in ``.old-<key>-<hex>``: with
    the row's folder missing (a), or beside the new files of a put that never committed
    (b; told by ``record.json``); or an ``.old`` folder that is garbage (c); or one nobody
    can tell (d: no record.json, reported by verify)."""
    path = tmp_path / "rbench.sqlite"
    recs, keys = _schema_3_store(path, rec, 5)
    art = tmp_path / "artifacts"
    hexname = "0" * 32
    (art / keys[1]).rename(art / f".old-{keys[1]}-{hexname}")                         # a
    (art / keys[2]).rename(art / f".old-{keys[2]}-{hexname}")                         # b
    (art / keys[2]).mkdir()
    (art / keys[2] / "record.json").write_text(json.dumps(rec.to_dict()))
    (art / keys[2] / "x.txt").write_text("uncommitted")
    shutil.copytree(art / keys[3], art / f".old-{keys[3]}-{hexname}")                 # c
    (art / f".old-{keys[3]}-{hexname}" / "record.json").write_text("{}")
    for d in (art / keys[4], art / f".old-{keys[4]}-{hexname}"):                      # d
        d.mkdir(exist_ok=True)
        (d / "record.json").unlink(missing_ok=True)
    (art / f".tmp-{keys[0]}-{hexname}").mkdir()
    with Store(path) as s:
        assert s.user_version == store.schema_version()
        for i, k in enumerate(keys[:4]):
            assert s.artifact_dir(k) == art / k
            assert (art / k / "x.txt").read_text() == str(i)
            assert json.loads((art / k / "record.json").read_text()) == recs[i].to_dict()
        problems = s.verify()
        assert len(problems) == 2 and f".old-{keys[4]}-" in problems[1]
        assert problems[0] == f"run {keys[4]}: missing artifacts record.json"
        assert sorted(p.name for p in art.iterdir()) == sorted(
            keys + [f".old-{keys[4]}-{hexname}"])
        s.put(recs[0], artifacts={"y.txt": "new"})      # a re-put moves to its own folder
        assert not (art / keys[0]).exists() and s.artifact_dir(keys[0]).name != keys[0]
        assert [p.name for p in s.artifact_dir(keys[0]).iterdir()] == ["y.txt"]


# ------------------------------------------------------------------------------ claims
_CLAIM_SCRIPT = """
import sys, time
from rbench import store
s = store.Store(sys.argv[1])
print(s.claim(sys.argv[2], "other"), flush=True)
time.sleep(600)
"""


def test_claims_skip_live_owners_and_take_over_dead_ones(st, rec):
    k = record.record_key(rec)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get(
        "PYTHONPATH", "")]))
    proc = subprocess.Popen([sys.executable, "-c", _CLAIM_SCRIPT, str(st.path), k],
                            stdout=subprocess.PIPE, text=True, env=env)
    try:
        assert proc.stdout.readline() == "claimed\n"
        assert st.claim(k, "mine") == "held"              # a live other process has it
        st.collect_garbage()
        assert st.claim(k, "mine") == "held"
    finally:
        _kill_after(proc, 0)
    assert st.claim(k, "mine") == "claimed"               # its owner died: taken over
    assert st.claim(k, "mine") == "claimed"               # claiming again is harmless
    st.put(rec, sweep="mine")                             # the put releases it
    assert st._conn.execute("SELECT count(*) FROM claims").fetchone()[0] == 0
    assert st.claim(k, "mine") == "stored"
    since = store.utc_now()
    assert st.claim(k, "mine", redo_before=since) == "claimed"   # a rerun redoes it
    st.put(rec)
    assert st.claim(k, "mine", redo_before=since) == "stored"    # redone since: done
    st.release_claims()


def test_claims_of_impostors_and_other_hosts(st):
    """Our pid with another start time is a dead process (pid reuse); another host's
    claim counts as live for FOREIGN_TTL_S."""
    host, pid, start = store._me()
    old = "2000-01-01T00:00:00+00:00"
    with st._write() as c:
        c.executemany("INSERT INTO claims (key, sweep, host, pid, start, since_utc) VALUES "
                      "(?, 'x', ?, ?, ?, ?)", [("reused", host, pid, "0:1", store.utc_now()),
                                               ("remote", "elsewhere", 1, "0:1", store.utc_now()),
                                               ("expired", "elsewhere", 1, "0:1", old)])
    assert st.claim("reused", "mine") == "claimed"
    assert st.claim("remote", "mine") == "held"
    assert st.claim("expired", "mine") == "claimed"
    st.release_claims()
    assert [k for (k,) in st._conn.execute("SELECT key FROM claims")] == ["remote"]

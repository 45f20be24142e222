"""`rbench results list|show|export` through click's CliRunner."""
import json
import math

import pandas as pd
import pytest
from click.testing import CliRunner

from rbench import api
from rbench.run import record
from rbench.cli import main
from rbench.graph.outliers import OutlierSpec
from rbench.store import Store


def run(*args, ok=True):
    r = CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)
    if ok:
        assert r.exit_code == 0, r.output
    return r


def variant(rec, i, **changes):
    spec = {**rec.spec, "options": {**rec.spec["options"], "max_iterations": 1000 + i}}
    return rec.replace(spec=spec, spec_hash=record.spec_hash(spec), **changes)


@pytest.fixture(scope="module")
def filled(tmp_path_factory):
    rec = api.run(api.RunSpec(dataset="synthetic:manhattan2d?n=100&seed=1",
                              outliers=OutlierSpec(ratio=0.1, seed=0))).record
    recs = [rec,
            variant(rec, 1, method="huber", status="failed", message="boom", cost=None,
                    ate_trans_m=None, iterations=None, reference_ok=None, outliers=None,
                    warnings=("w1",)),
            variant(rec, 2, adapter="gtsam", dataset="other", status="timeout"),
            variant(rec, 3, method="huber", adapter="g2o", status="skipped", tp=None)]
    path = tmp_path_factory.mktemp("store") / "rbench.sqlite"
    with Store(path) as s:
        keys = [s.put(r, sweep="s1" if i < 2 else "s2") for i, r in enumerate(recs)]
    return path, recs, keys


def test_help():
    for cmd in (["results"], ["results", "list"], ["results", "show"], ["results", "export"]):
        assert "Usage:" in run(*cmd, "--help").output


def test_missing_store_is_an_error(tmp_path):
    missing = tmp_path / "none.sqlite"
    for cmd in (["list"], ["show", "abc"], ["export", "-o", tmp_path / "x.csv"]):
        r = run("results", *cmd, "--store", missing, ok=False)
        assert r.exit_code == 1
        assert r.output.strip() == f"rbench: error: no result store at {missing}"
    assert not missing.exists()


def test_list_table_and_filters(filled):
    path, recs, keys = filled
    lines = run("results", "list", "--store", path).output.splitlines()
    assert lines[0].split() == ["key", "dataset", "outliers", "R", "method", "adapter",
                                "status", "ate_m", "time_s"]
    assert len(lines) == 5 and [ln.split()[0] for ln in lines[1:]] == [k[:12] for k in keys]
    row = lines[1].split()
    ratio = recs[0].outliers / recs[0].loop_closures
    assert row[2:7] == [str(recs[0].outliers), f"{ratio:.3g}", "l2", "numpy", "converged"]
    assert row[7] == f"{recs[0].ate_trans_m:.4f}" and row[8] == f"{recs[0].total_time_s:.2f}"
    # unlabelled: count and ratio unknown, never 0
    assert lines[2].split()[2:4] == ["-", "-"] and lines[2].split()[7] == "-"
    out = run("results", "list", "--store", path, "--method", "huber", "--status", "failed",
              "--status", "skipped").output.splitlines()
    assert [ln.split()[0] for ln in out[1:]] == [keys[1][:12], keys[3][:12]]
    out = run("results", "list", "--store", path, "--sweep", "s2", "--adapter", "gtsam",
              "--dataset", "other").output.splitlines()
    assert [ln.split()[0] for ln in out[1:]] == [keys[2][:12]]
    assert run("results", "list", "--store", path, "--sweep", "nope").output == "no runs\n"
    data = json.loads(run("results", "list", "--store", path, "--sweep", "s1",
                          "--json").output)
    assert [d["key"] for d in data] == keys[:2] and data[0]["sweeps"] == ["s1"]
    assert [record.RunRecord.from_dict(d["record"]) for d in data] == recs[:2]


def test_show(filled):
    path, recs, keys = filled
    out = run("results", "show", keys[1][:10], "--store", path).output
    assert record.RunRecord.from_dict(json.loads(out)) == recs[1]
    r = run("results", "show", "zzz", "--store", path, ok=False)
    assert r.exit_code == 1 and r.output.startswith("rbench: error: no run 'zzz'")


def _rows(df):
    """Rows as plain Python values, every missing value as None (CSV has no types)."""
    def plain(v):
        if v is None or v is pd.NA or (isinstance(v, float) and math.isnan(v)):
            return None
        return v.item() if hasattr(v, "item") else v
    return [[plain(v) for v in row] for row in df.astype(object).itertuples(index=False)]


@pytest.mark.parametrize("name,fmt", [("runs.csv", None), ("runs.parquet", None),
                                      ("runs.pq", None), ("runs.dat", "csv"),
                                      ("runs.out", "parquet")])
def test_export_reads_back_the_same_rows(filled, tmp_path, name, fmt):
    path, recs, keys = filled
    out = tmp_path / "sub" / name
    args = ["results", "export", "--store", path, "-o", out, "--sweep", "s1", "--sweep", "s2",
            "--status", "converged", "--status", "failed", "--status", "timeout"]
    r = run(*args, *(["--format", fmt] if fmt else []))
    kind = fmt or ("csv" if name.endswith(".csv") else "parquet")
    assert r.output == f"exported 3 runs to {out} ({kind})\n"
    with Store(path) as s:
        expected = s.dataframe(status=["converged", "failed", "timeout"])
    back = pd.read_csv(out) if kind == "csv" \
        else pd.read_parquet(out)
    assert list(back.columns) == list(expected.columns)
    assert list(back["key"]) == keys[:3]
    assert _rows(back) == _rows(expected)
    if kind == "parquet":   # typed: nullable ints and bools survive
        pd.testing.assert_frame_equal(back, expected, check_dtype=False)
        assert str(back["iterations"].dtype) == "Int64"
    assert json.loads(back["warnings"][1]) == ["w1"]
    assert [p.name for p in out.parent.iterdir()] == [name]


def test_export_format_must_be_known(filled, tmp_path):
    path, _, _ = filled
    r = run("results", "export", "--store", path, "-o", tmp_path / "runs.xlsx", ok=False)
    assert r.exit_code == 1 and "give --format csv, parquet or jsonl" in r.output



def readers(key, out):
    """Every command that reads a store, with its arguments."""
    return (["results", "list"], ["results", "list", "--json"], ["results", "show", key],
            ["results", "export", "-o", out / "x.csv"], ["report", "--no-plots", "-o",
                                                         out / "report"])


def _not_stores(folder):
    """A zero-byte file, a text file and another program's SQLite database."""
    import sqlite3

    (folder / "empty.sqlite").write_bytes(b"")
    (folder / "text.sqlite").write_text("not a database\n" * 100)
    with sqlite3.connect(folder / "other.sqlite") as c:
        c.execute("CREATE TABLE t (x)")
    return {p: p.read_bytes() for p in folder.iterdir()}


def test_reading_commands_never_change_a_file_that_is_not_a_store(tmp_path):
    before = _not_stores(tmp_path)
    for path in before:
        for cmd in readers("abc", tmp_path):
            r = run(*cmd, "--store", path, ok=False)
            assert r.exit_code == 1
            assert r.output.count("\n") == 1 and r.output.startswith(
                f"rbench: error: {path}: not a result store ("), (cmd, r.output)
    assert {p: p.read_bytes() for p in tmp_path.iterdir()} == before


def test_reading_commands_leave_the_store_file_as_it_was(filled, tmp_path):
    path, _, keys = filled
    before = path.read_bytes()
    for cmd in readers(keys[0][:8], tmp_path):
        run(*cmd, "--store", path)
    assert path.read_bytes() == before

"""rbench report on a store built by a real (small) sweep, on a derived store with failures,
unsupported and missing pairs, and the HTML page in a real headless browser."""
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from rbench.run import record
from rbench import report
from rbench.cli import main
from rbench.report import agreement, plots, render, tables
from rbench.store import Store
from rbench.sweep import config, run_sweep

SWEEP = {"name": "fixture", "datasets": ["synthetic:manhattan2d?n=100&seed=3"],
         "adapters": ["numpy", "gtsam"], "seeds": 2, "outliers": {"ratio": [0.0, 0.2, 0.5]},
         "methods": [{"name": "l2"}, {"name": "huber"}, {"name": "gnc-tls"}],
         "options": {"max_iterations": 50}}
DS = SWEEP["datasets"][0]
RUNS = (1 + 2 * 2) * 3 * 2      # (clean + 2 ratios x 2 seeds) x 3 methods x 2 adapters


def cli(*args, code=0):
    r = CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)
    assert r.exit_code == code, r.output
    return r


@pytest.fixture(scope="session")
def sweep_store(tmp_path_factory):
    """A store filled by a real sweep (30 runs, seconds)."""
    path = tmp_path_factory.mktemp("report-store") / "rbench.sqlite"
    with Store(path) as st:
        summary = run_sweep(config.expand(SWEEP, "fixture"), st, jobs=2)
    assert summary.done == RUNS and summary.failed == 0
    return path


def _variant(rec, tag, **changes):
    spec = {**rec.spec, "options": {**rec.spec["options"], "tag": tag}}
    return rec.replace(spec=spec, spec_hash=record.spec_hash(spec), **changes)


@pytest.fixture(scope="session")
def broken_store(sweep_store, tmp_path_factory):
    """The fixture's runs with failures, a timeout, an unsound reference, a null ATE, an
    unsupported adapter and a missing pair (l2 @ numpy at 50 % not stored)."""
    path = tmp_path_factory.mktemp("broken-store") / "rbench.sqlite"
    with Store(sweep_store) as src, Store(path) as dst:
        for e in src.entries():
            r = e.record
            ratio = tables.level(r)[1]
            seed = (r.spec.get("outliers") or {}).get("seed")
            if (r.method, r.adapter, ratio) == ("l2", "numpy", 0.5):
                continue                                          # missing pair
            if (r.method, r.adapter, ratio) == ("huber", "gtsam", 0.5):
                r = r.replace(status="timeout" if seed == 0 else "failed", ate_trans_m=None,
                              solver_time_s=None, iterations=None)
            if (r.method, r.adapter, ratio, seed) == ("gnc-tls", "numpy", 0.2, 0):
                r = r.replace(reference_ok=False)
            if (r.method, r.adapter, ratio) == ("l2", "gtsam", 0.0):
                r = r.replace(ate_trans_m=None, reference="none")
            files = {n: (src.artifact_dir(e.key) / n).read_bytes() for n in e.artifact_names}
            dst.put(r, key=e.key, sweep="broken", artifacts=files)
            if r.method == "huber" and r.adapter == "numpy":     # dcs unsupported on g2o
                u = _variant(r, "u", method="dcs", adapter="g2o", status="unsupported",
                             ate_trans_m=None, precision=None, recall=None, f1=None,
                             solver_time_s=None, iterations=None)
                dst.put(u, sweep="broken")
    return path


@pytest.fixture(scope="session")
def rep(sweep_store):
    with Store(sweep_store) as st:
        return report.build(st, compare=("gnc-tls", "l2"))


# ------------------------------------------------------------------------------ tables
def test_cells_match_the_records(rep, sweep_store):
    assert rep.sweep == "fixture" and len(rep.runs) == RUNS and rep.datasets == [DS]
    with Store(sweep_store) as st:
        recs = st.records(sweep="fixture")
    clean_l2 = [r.ate_trans_m for r in recs if r.method == "l2" and not r.spec["outliers"]]
    assert rep.baselines[DS] == pytest.approx(float(np.median(clean_l2)))
    bound = max(2.0 * rep.baselines[DS], 0.05)
    assert rep.bound(DS) == pytest.approx(bound)
    c = rep.cells
    assert len(c) == 3 * 2 * 3
    for row in c.to_dict("records"):
        mine = [r for r in recs if (r.method, r.adapter, tables.level(r)[0])
                == (row["method"], row["adapter"], row["level"])]
        ates = [r.ate_trans_m for r in mine]
        assert row["runs"] == len(mine) == (1 if row["ratio"] == 0 else 2)
        assert row["outliers"] == mine[0].outliers and row["ratio"] == tables.level(mine[0])[1]
        assert row["outlier_ratio"] == pytest.approx(float(np.median(
            [r.outliers / r.loop_closures for r in mine])))
        assert row["ate_median_m"] == pytest.approx(float(np.median(ates)))
        assert row["ate_q25_m"] <= row["ate_median_m"] <= row["ate_q75_m"]
        assert row["ate_ci95_lo_m"] <= row["ate_median_m"] <= row["ate_ci95_hi_m"]
        assert row["successes"] == sum(a <= bound for a in ates)
        assert row["iterations"] == pytest.approx(float(np.median([r.iterations for r in mine])))
    # robust beats plain least squares at 50 % outliers
    gnc = c[(c["method"] == "gnc-tls") & (c["ratio"] == 0.5)]
    l2 = c[(c["method"] == "l2") & (c["ratio"] == 0.5)]
    assert gnc["ate_median_m"].max() < l2["ate_median_m"].min()
    assert set(gnc["successes"]) == {2} and set(l2["successes"]) == {0}


def _counts(store_path, ratio):
    """The outlier counts of the stored runs at the asked ``ratio``."""
    with Store(store_path) as st:
        return {r.outliers for r in st.records() if (r.spec["outliers"] or {}).get("ratio")
                == ratio}


def test_tables_layout_and_notes(rep, sweep_store):
    tabs = list(rep.tables[DS])
    assert [t.anchor.rsplit("-", 1)[1] for t in tabs] == ["ate", "success", "detection", "time",
                                                          "objective", "agreement"]
    (n20,), (n50,) = _counts(sweep_store, 0.2), _counts(sweep_store, 0.5)
    agree = tabs.pop()        # numpy and gtsam on every instance: all compared
    assert agree.header == ["method", "clean", f"R 0.2 (n = {n20})", f"R 0.5 (n = {n50})"]
    assert [r[0] for r in agree.rows] == ["gnc-tls", "huber", "l2"]
    assert all(c.split("/")[1] == ("1" if i == 0 else "2")
               for r in agree.rows for i, c in enumerate(r[1:]))
    for t in tabs:     # a ratio sweep: columns by the ratio asked, the count beside it
        assert t.header == ["method @ adapter", "clean", f"R 0.2 (n = {n20})",
                            f"R 0.5 (n = {n50})"]
        assert len(t.rows) == 6 and all(len(r) == 4 for r in t.rows)
        assert any("max(2 x ATE of the clean-graph L2 run" in n for n in t.notes)
        assert any(f"bound {rep.bound(DS):.4g} m" in n for n in t.notes)
    success = {r[0]: r[1:] for r in tabs[1].rows}
    assert success["gnc-tls @ numpy"] == ["1/1", "2/2", "2/2"]
    assert success["l2 @ gtsam"][2] == "0/2"
    objective = {r[0]: r[1:] for r in tabs[4].rows}     # the diagnostic, counted per cell
    for row in tabs[4].rows:
        for cell in row[1:]:
            assert cell == "–" or cell.endswith("(of 1)") or cell.endswith("(of 2)"), cell
    assert objective["l2 @ numpy"][0] == "1 at X* (of 1)"   # the clean L2 run is X* itself
    assert any("objective prefers" in n and "X*" in n for n in tabs[4].notes)
    md = render.markdown(tabs[0])
    assert md.count("\n|") >= 8 and "IQR" in md and "CI" in md
    assert "\\toprule" in render.latex(tabs[0]) and "\\%" in render.latex(tabs[0])


def test_summary_and_compare(rep):
    s = rep.summary
    assert s.rows[0][0] == DS and s.rows[0][3].startswith("gnc-tls @ ")
    t = rep.sign_test
    # gnc-tls beats l2 on 2 ratios x 2 seeds x 2 adapters; l2 is the better estimator of
    # the clean graph (2 adapters)
    assert (t.wins, t.losses, t.ties) == (8, 2, 0)
    assert t.p_value == pytest.approx(112 / 1024)
    assert rep.comparison.rows[0][1:5] == ["clean", "0", "2", "0"]
    assert rep.comparison.rows[-1][:5] == ["all", "all", "8", "2", "0"]


def test_report_of_failures_unsupported_and_missing(broken_store):
    with Store(broken_store) as st:
        rep = report.build(st)
    assert rep.sweep == "broken"
    ate, success = rep.tables[DS][0], rep.tables[DS][1]
    rows = {r[0]: r[1:] for r in ate.rows}
    cols = ate.header[1:]
    assert "dcs @ g2o" in rows and set(rows["dcs @ g2o"]) == {"unsupported"}
    half = next(c for c in cols if c.startswith("R 0.5 (n = "))
    huber = rows["huber @ gtsam"][cols.index(half)]
    assert huber.startswith("–") and "2/2 failed (1 failed, 1 timeout)" in huber
    assert rows["l2 @ numpy"][cols.index(half)] == "not run"
    assert rows["l2 @ gtsam"][cols.index("clean")].startswith("n/a (no reference)")
    assert "gnc-tls @ numpy †" in rows                      # unsound reference marked
    assert any(n.startswith("†") for n in ate.notes)
    srows = {r[0]: r[1:] for r in success.rows}
    assert srows["huber @ gtsam"][cols.index(half)].startswith("0/2")  # failures count
    cell = rep.cells[(rep.cells["method"] == "huber") & (rep.cells["adapter"] == "gtsam")
                     & (rep.cells["ratio"] == 0.5)].iloc[0]
    assert cell["ate_median_m"] is None and cell["failed"] == 2 and cell["finished"] == 0
    # the baseline survives a null clean-L2 ATE on one adapter; filters keep it
    assert rep.baselines[DS] is not None
    with Store(broken_store) as st:
        only = report.build(st, filters=tables.parse_filters(["method=huber", "ratio=0.5"]))
    assert set(only.runs["method"]) == {"huber"} and set(only.runs["ratio"]) == {0.5}
    assert only.baselines == rep.baselines


# ------------------------------------------------------------------------------ outlier levels
COUNT_SWEEP = {"name": "counts", "datasets": [DS], "adapters": ["numpy"], "seeds": 2,
               "outliers": {"count": [0, 10, 30]},
               "methods": [{"name": "l2"}, {"name": "gnc-tls"}], "options": {"max_iterations": 50}}


def _rendered(store_path, out, sweep=None):
    """The Markdown and HTML reports (no figures) of ``sweep`` in ``store_path``."""
    sweep_args = ("--sweep", sweep) if sweep else ()
    for fmt in ("md", "html"):
        cli("report", "--store", store_path, *sweep_args, "--format", fmt, "-o", out / fmt,
            "--no-plots")
    return (out / "md" / "report.md").read_text(), (out / "html" / "report.html").read_text()


def test_a_ratio_sweep_states_the_counts_too(sweep_store, tmp_path):
    """Columns by the ratio asked, with the count beside it, in Markdown, HTML and the
    paired comparison; the CSV cells carry both as numbers."""
    md, html = _rendered(sweep_store, tmp_path)
    (n20,), (n50,) = _counts(sweep_store, 0.2), _counts(sweep_store, 0.5)
    for label in (f"R 0.2 (n = {n20})", f"R 0.5 (n = {n50})"):
        assert f"| {label} |" in md and f'<th scope="col">{label}</th>' in html
    assert "| dataset | clean | R 0.2 | R 0.5 |" in md and f"; n = {n50} |" in md
    assert "Outliers: R = outliers / loop closures" in md
    with Store(sweep_store) as st:
        rep = report.build(st, compare=("gnc-tls", "l2"))
    assert rep.comparison.header[1] == "outliers"
    assert [r[1] for r in rep.comparison.rows[:-1]] == ["clean", f"R 0.2 (n = {n20})",
                                                        f"R 0.5 (n = {n50})"]
    half = rep.cells[rep.cells["level"] == "ratio=0.5"]
    assert set(half["outliers"]) == {n50} and set(half["ratio"]) == {0.5}


@pytest.fixture(scope="session")
def count_store(tmp_path_factory):
    """A real sweep whose outliers are given as counts (10 runs)."""
    path = tmp_path_factory.mktemp("count-store") / "rbench.sqlite"
    with Store(path) as st:
        summary = run_sweep(config.expand(COUNT_SWEEP, "counts"), st, jobs=2)
    assert summary.done == 10 and summary.failed == 0
    return path


def test_a_count_sweep_is_labelled_by_the_counts_and_states_r(count_store, tmp_path):
    """Columns by the count asked, with R of the solved graph beside it; the summary's
    columns by count, each cell with its dataset's R; ``--filter count=N``."""
    with Store(count_store) as st:
        recs = st.records()
    r = {n: {x.outlier_ratio for x in recs if x.outliers == n} for n in (10, 30)}
    (r10,), (r30,) = r[10], r[30]
    assert r10 == 10 / next(x.loop_closures for x in recs if x.outliers == 10)
    md, html = _rendered(count_store, tmp_path)
    for label in (f"n = 10 (R {r10:.3g})", f"n = 30 (R {r30:.3g})"):
        assert f"| {label} |" in md and f'<th scope="col">{label}</th>' in html
    assert "| dataset | clean | n = 10 | n = 30 |" in md and f"; R {r30:.3g} |" in md
    assert "%" not in md.split("| dataset |")[1].split("\n")[0]
    with Store(count_store) as st:
        rep = report.build(st)
        only = report.build(st, filters=tables.parse_filters(["count=30"]))
    assert rep.tables[DS][0].header[1:] == ["clean", f"n = 10 (R {r10:.3g})",
                                            f"n = 30 (R {r30:.3g})"]
    assert list(rep.cells["level"].unique()) == ["clean", "count=10", "count=30"]
    assert set(only.runs["count"]) == {30} and set(only.runs["outliers"]) == {30}
    assert rep.baselines[DS] is not None                      # the count-0 runs are clean


MODEL_SWEEP = {"name": "models", "datasets": [DS], "adapters": ["numpy"], "seeds": 2,
               "outliers": [{"model": "random", "ratio": [0.0, 0.3]},
                            {"model": "group", "group_size": 5, "ratio": 0.3}],
               "methods": [{"name": "l2"}, {"name": "dcs"}], "options": {"max_iterations": 50}}


def test_two_outlier_models_are_two_sections_never_one_pooled_cell(tmp_path):
    """Random and group outliers at the same R are different experiments: the report has
    one section per model (``dataset · model``), each with the clean runs and its baseline,
    its cells holding that model's runs only; the intro counts each run once, and
    ``--filter dataset=NAME`` keeps both sections."""
    path = tmp_path / "rbench.sqlite"
    with Store(path) as st:
        summary = run_sweep(config.expand(MODEL_SWEEP, "models"), st, jobs=2)
        assert summary.done == (1 + 2 + 2) * 2 and summary.failed == 0
        rep = report.build(st)
        only = report.build(st, filters=tables.parse_filters([f"dataset={DS}"]))
        recs = {e.key: e.record for e in st.entries()}
    random, group = tables.section(DS, "random"), tables.section(DS, "group")
    assert rep.datasets == [random, group] and only.datasets == rep.datasets
    c = rep.cells.set_index(["dataset", "method", "level"])
    for sec, model in ((random, "random"), (group, "group")):
        assert c.loc[(sec, "dcs", "ratio=0.3"), "runs"] == 2                # not 4
        assert rep.baselines[sec] is not None and c.loc[(sec, "l2", "clean"), "runs"] == 1
        keys = rep.runs[(rep.runs["dataset"] == sec) & (rep.runs["level"] != "clean")]["key"]
        assert {recs[k].spec["outliers"]["model"] for k in keys} == {model}
    md, _ = _rendered(path, tmp_path)
    assert "10 runs (0 failed, 0 unsupported) on 1 dataset(s), 2 sections" in md
    assert f"## {random}" in md and f"## {group}" in md


def _run(adapter, seed, status, ate, success, method="dcs", lvl="ratio=0.5"):
    return {"dataset": "D", "method": method, "adapter": adapter, "level": lvl, "ratio": 0.5,
            "outliers": 40, "seed": seed, "status": status,
            "ok": status in tables.OK_STATUSES, "ate_m": ate, "success": success}


def test_the_agreement_table_lists_where_adapters_part():
    """Per method and level, k of n instances where the adapters part -- one finishes where
    another fails, one succeeds where another does not, or (one succeeding) ATEs apart by
    more than the bound -- each parting instance a line under the table; adapters that all
    fail at different wrong maps agree; a method on one adapter is not compared."""
    import pandas as pd

    runs = pd.DataFrame([
        _run("numpy", 0, "converged", 0.01, True), _run("gtsam", 0, "converged", 0.012, True),
        _run("numpy", 1, "converged", 0.01, True), _run("gtsam", 1, "timeout", None, False),
        _run("numpy", 2, "converged", 0.01, True), _run("gtsam", 2, "converged", 0.9, False),
        _run("numpy", 3, "converged", 0.02, True), _run("gtsam", 3, "converged", 0.04, True),
        _run("numpy", 0, "converged", 9.0, False, "l2"),
        _run("gtsam", 0, "max-iterations", 12.0, False, "l2"),
        _run("numpy", 0, "converged", 0.01, True, "sc"),
    ], dtype=object)
    t = agreement.agreement_table(runs, "D", 0.05)
    assert t.header == ["method", "R 0.5 (n = 40)"]
    assert t.rows == [["dcs", "2/4"], ["l2", "0/1"]]
    assert t.notes[1:] == ["dcs, R 0.5 seed 1: gtsam timeout –; numpy converged 0.01 m",
                           "dcs, R 0.5 seed 2: gtsam converged 0.9 m; numpy converged 0.01 m"]
    assert agreement.agreement_table(runs[runs["method"] == "sc"], "D", 0.05) is None


def test_files_as_given_and_unlabelled(tmp_path):
    """A labelled file without an outlier spec: its labels' R and n; an unlabelled file:
    both unknown (null, never 0), its own column, never the clean baseline."""
    from rbench import api

    labelled = tmp_path / "m.g2o"
    api.inject_to_file(DS, api.OutlierSpec(count=12, seed=1), labelled)
    plain = tmp_path / "plain.g2o"
    plain.write_text("".join(line for line in labelled.read_text().splitlines(True)
                             if not line.startswith("# rbench:outlier")))
    recs = [api.run(api.RunSpec(dataset=str(d), method=api.MethodSpec.parse(m))).record
            for d in (labelled, plain) for m in ("l2", "gnc-tls")]
    assert [r.labels for r in recs] == ["sidecar", "sidecar", "none", "none"]
    with Store(tmp_path / "rbench.sqlite") as st:
        for r in recs:
            st.put(r, sweep="files")
        rep = report.build(st)
    given, none = recs[0], recs[2]
    assert given.outliers == 12 and none.outliers is None and none.outlier_ratio is None
    runs = rep.runs.set_index("dataset")
    assert set(runs.loc[str(plain), "level"]) == {"unlabelled"}
    assert runs.loc[str(plain), "outliers"].isna().all()
    assert runs.loc[str(plain), "outlier_ratio"].isna().all()
    assert rep.tables[str(labelled)][0].header[1:] == [
        f"as given (R {given.outlier_ratio:.3g}, n = 12)"]
    assert rep.tables[str(plain)][0].header[1:] == ["unlabelled"]
    cells = rep.cells.set_index("dataset")
    assert cells.loc[str(plain), "outlier_ratio"].isna().all()
    assert rep.baselines[str(labelled)] is None and rep.baselines[str(plain)] is None
    rows = {r[0]: r[1:] for r in rep.summary.rows}
    assert rows[str(labelled)][0].endswith(f"; R {given.outlier_ratio:.3g}, n = 12")


# ------------------------------------------------------------------------------ plots
def _decodes(png: Path) -> None:
    import matplotlib.image as mpimg

    a = mpimg.imread(png)
    assert a.shape[0] > 50 and a.shape[1] > 50


def test_plots_png_and_svg(rep, sweep_store, tmp_path):
    with Store(sweep_store) as st:
        figs = report.figures(rep, tmp_path, store=st)
    pngs = [p for p, _ in figs[DS]]
    stems = {p.stem.split("-", 1)[-1] for p in pngs}
    for kind in ("ate", "success", "time", "tradeoff", "precision", "recall", "crosslib"):
        assert any(s.endswith(kind) for s in stems), (kind, stems)
    assert sum(p.stem.startswith("traj-") for p in pngs) == 2     # winner and L2
    for p in pngs:
        _decodes(p)
        svg = p.with_suffix(".svg").read_text()
        assert svg.lstrip().startswith("<?xml") and "<svg" in svg


def test_figures_put_the_count_on_a_top_axis(rep, sweep_store):
    """The figures' x axis is R; a top axis gives each level's outlier count n."""
    (n20,), (n50,) = _counts(sweep_store, 0.2), _counts(sweep_store, 0.5)
    plt = plots._plt()
    fig, ax = plt.subplots()
    try:
        plots._count_axis(ax, rep.cells[rep.cells["dataset"] == DS])
        (top,) = ax.child_axes
        assert list(top.get_xticks()) == [0.0, 0.2, 0.5] and top.get_xlabel() == "outliers n"
        assert [t.get_text() for t in top.get_xticklabels()] == ["0", str(n20), str(n50)]
    finally:
        plt.close(fig)


def test_colors_are_consistent():
    a = plots.method_colors(["l2", "huber", "gnc-tls"])
    b = plots.method_colors(["gnc-tls", "l2", "huber", "l2"])
    assert a == b and len(set(a.values())) == 3
    assert set(a.values()) <= set(plots.OKABE_ITO)


def test_trajectory_overlay_3d(tmp_path):
    rng = np.random.default_rng(0)
    ids = np.arange(30)
    ref = np.cumsum(rng.normal(size=(30, 3)), axis=0)
    import pandas as pd

    w = pd.DataFrame({"edge": [0, 1, 2], "from_id": [0, 3, 5], "to_id": [20, 25, 29],
                      "kind": ["loop", "loop", "loop"], "is_outlier": [False, True, True],
                      "weight": [1.0, 0.0, 0.9]})
    (png, svg) = plots.trajectory_overlay(ref + 0.1, ref, ids, w, tmp_path, "t3", "3d", 3)
    _decodes(png)
    assert "<svg" in svg.read_text()


# ------------------------------------------------------------------------------ command
def test_cli_formats(sweep_store, tmp_path):
    for fmt, name in (("md", "report.md"), ("latex", "report.tex"), ("csv", "cells.csv")):
        out = tmp_path / fmt
        r = cli("report", "--store", sweep_store, "--format", fmt, "-o", out, "--no-plots")
        assert f"wrote {out / name}" in r.output
    md = (tmp_path / "md" / "report.md").read_text()
    assert "Summary" in md and "success: the run finished" in md
    import pandas as pd

    cells = pd.read_csv(tmp_path / "csv" / "cells.csv")
    assert len(cells) == 18 and {"ate_median_m", "ate_ci95_lo_m", "success_rate"} <= set(cells)
    assert len(pd.read_csv(tmp_path / "csv" / "runs.csv")) == RUNS
    r = cli("report", "--store", sweep_store, "--format", "md", "-o", tmp_path / "c",
            "--no-plots", "--compare", "gnc-tls@numpy", "l2@numpy")
    assert "gnc-tls@numpy vs l2@numpy: 4 wins, 1 losses" in r.output
    cli("report", "--store", sweep_store, "--format", "csv", "-o", tmp_path / "cc",
        "--compare", "gnc-tls", "l2")
    cmp = pd.read_csv(tmp_path / "cc" / "compare.csv")
    assert list(cmp.iloc[-1])[:5] == ["all", "all", 8, 2, 0]


def test_cli_errors(sweep_store, tmp_path):
    r = cli("report", "--store", tmp_path / "none.sqlite", code=1)
    assert "rbench: error: no result store" in r.output
    r = cli("report", "--store", sweep_store, "--sweep", "nope", code=1)
    assert "rbench: error: no sweep 'nope'" in r.output
    r = cli("report", "--store", sweep_store, "--filter", "colour=red", code=1)
    assert "rbench: error: --filter" in r.output
    r = cli("report", "--store", sweep_store, "--filter", "method=none", code=1)
    assert "no runs match" in r.output
    r = cli("report", "--store", sweep_store, "--compare", "huber@numpy", "l2", code=1)
    assert "adapter on both sides" in r.output


# ------------------------------------------------------------------------------ browser
CHROMIUM = "/usr/bin/chromium"


def _browser():
    """Debian's chromium driven by Playwright.  `make test` installs chromium when missing
    and root (`make browser`), so a missing one fails as root and in CI
    (RBENCH_REQUIRE_DATA=1, as tests/conftest.py) and skips only otherwise."""
    msg = None
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        msg = "playwright is not installed (pip install -e '.[test]')"
    exe = shutil.which("chromium") or (CHROMIUM if os.path.exists(CHROMIUM) else None)
    if msg is None and exe is None:
        msg = "no chromium (apt-get install chromium; make test installs it as root)"
    if msg is not None:
        if os.environ.get("RBENCH_REQUIRE_DATA") == "1" or os.geteuid() == 0:
            pytest.fail(msg + "; run `make browser` (or make test)")
        pytest.skip(msg)
    return sync_playwright, exe


def test_html_in_a_headless_browser(broken_store, tmp_path):
    """The page in chromium at a laptop's width (1280 px): every figure shown at its drawn
    size, so its smallest text is at least 9 pt on the page (the cross-library panel and
    the trajectories included), tables that sort, and a screenshot that shows it."""
    import matplotlib.image as mpimg

    sync_playwright, exe = _browser()
    out = tmp_path / "html"
    cli("report", "--store", broken_store, "--format", "html", "-o", out)
    page_path = out / "report.html"
    text = page_path.read_text()
    assert "http://" not in text.replace("http://www.w3.org", "")   # nothing fetched
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=exe, args=["--no-sandbox"])
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 900})
            page.goto(page_path.resolve().as_uri())
            page.wait_for_load_state("load")
            images = page.evaluate("""Array.from(document.images).map(i => [i.complete,
                i.naturalWidth, i.naturalHeight])""")
            shown = page.evaluate("""Array.from(document.images).map(i => [i.alt,
                i.naturalWidth, i.getBoundingClientRect().width,
                parseFloat(i.dataset.fontPt)])""")
            page.screenshot(path=str(tmp_path / "page.png"), full_page=True)
            cross = page.locator("img[alt*='cross-library']").first
            cross.screenshot(path=str(tmp_path / "crosslib.png"))
            cross_css = cross.bounding_box()["width"]
            tables_ = page.evaluate("""Array.from(document.querySelectorAll('table')).map(
                t => [t.tHead.rows[0].cells.length, t.tBodies[0].rows.length])""")
            first_before = page.evaluate(
                "document.querySelector('#" + tables.slug(DS) + "-ate tbody tr td')"
                ".textContent")
            page.click("#" + tables.slug(DS) + "-ate th:nth-child(1)")
            page.click("#" + tables.slug(DS) + "-ate th:nth-child(1)")   # descending
            first_after = page.evaluate(
                "document.querySelector('#" + tables.slug(DS) + "-ate tbody tr td')"
                ".textContent")
        finally:
            browser.close()
    assert len(images) >= 7        # 6 per dataset, 1+ trajectory
    assert all(c and w > 0 and h > 0 for c, w, h in images), images
    # the summary (one dataset) and four tables of 3 methods x 2 adapters + dcs @ g2o,
    # each with the clean / 20 % / 50 % columns
    # + the objective diagnostic, + the cross-library agreement (3 methods on two adapters)
    assert tables_ == [[4, 1]] + [[4, 7]] * 5 + [[4, 3]], tables_
    assert first_before != first_after           # the table sorted in the browser
    for alt, natural, width, font in shown:
        drawn_css = natural / plots.DPI * 96      # one figure inch is one CSS inch
        assert width >= drawn_css - 1.5, (alt[:60], natural, width)
        assert font * width / drawn_css >= plots.MIN_FONT_PT, (alt[:60], font, width)
    assert any("cross-library" in a for a, *_ in shown)
    assert any(a.startswith(DS + ": ") and "@" in a and "seed" in a for a, *_ in shown)
    shot = mpimg.imread(tmp_path / "page.png")
    assert shot.shape[1] == 1280 and shot.shape[0] > 3000      # the whole page
    crop = mpimg.imread(tmp_path / "crosslib.png")
    assert abs(crop.shape[1] - cross_css) <= 2 and cross_css > 1000   # not shrunk to a column
    assert crop[..., :3].std() > 0.05                              # drawn, not blank


def test_latest_sweep_is_the_last_one_added_to(sweep_store, tmp_path):
    with Store(sweep_store) as src, Store(tmp_path / "rbench.sqlite") as st:
        recs = src.records()[:2]
        assert report.latest_sweep(st) is None
        k1 = st.put(recs[0], sweep="b-first")
        st.put(recs[1], sweep="a-second")
        assert report.latest_sweep(st) == "a-second"
        st.add_to_sweep(k1, "c-third")           # an old run tagged by a newer sweep
        assert report.latest_sweep(st) == "c-third"
        assert report.build(st).sweep == "c-third" and len(report.build(st).runs) == 1


def test_method_variants_are_separate_rows(sweep_store):
    with Store(sweep_store) as st:
        recs = st.records(method="huber")[:2] + st.records(method="l2")[:1]
    k = [r.replace(spec={**r.spec, "method": {**r.spec["method"], "threshold": t}})
         for r, t in zip(recs[:2], (1.0, 2.5))]
    assert tables.method_names(k + recs[2:]) == ["huber(threshold=1.0)",
                                                 "huber(threshold=2.5)", "l2"]
    assert tables.method_names(recs) == ["huber", "huber", "l2"]


def test_baseline_without_a_clean_l2_run(rep):
    runs = rep.runs[rep.runs["method"] != "l2"].copy()
    assert tables.baselines(runs) == {DS: None}              # ground truth: no bound
    runs["reference"] = "clean-l2-optimum"
    assert tables.baselines(runs) == {DS: 0.0}               # the floor decides


# ------------------------------------------------------------------------------ issue 23
def _svg_text_sizes(svg: Path) -> tuple[float, list[float], list[str]]:
    """An SVG figure's width (inches), its texts' font sizes (pt) and its mathtext
    strings, read from what matplotlib wrote: each text is a group scaled by fontsize /
    100, preceded by a comment with the text."""
    import re

    s = svg.read_text()
    width_pt = float(re.search(r'<svg[^>]* width="([\d.]+)pt"', s).group(1))
    sizes = [100 * float(a) for a, b in re.findall(r"scale\(([\d.]+) -([\d.]+)\)", s)
             if a == b]
    maths = [t for t in re.findall(r"<!-- (.*?) -->", s) if "$" in t]
    return width_pt / 72, sizes, maths


def test_figure_text_is_legible_at_page_width(rep, sweep_store, tmp_path):
    """Every figure (one-panel, cross-library, time-accuracy, 2D and 3D trajectories) is
    drawn no wider than the page and with no text under 9 pt, measured in the SVG
    matplotlib wrote (independent of rbench's own account in the PNG); no mathtext
    (``10^k`` draws its exponent at 70 %)."""
    from rbench.report import html

    with Store(sweep_store) as st:
        figs = report.figures(rep, tmp_path, store=st)
    rng = np.random.default_rng(1)
    ref = np.cumsum(rng.normal(size=(40, 3)), axis=0)
    three_d = plots.trajectory_overlay(ref + 0.1, ref, np.arange(40), None, tmp_path, "t3",
                                       "a 3D title long enough to need wrapping on a panel "
                                       "of the page, like a run's own title with its key", 3)
    pngs = [p for p, _ in figs[DS]] + [three_d[0]]
    assert any("crosslib" in p.stem for p in pngs) and any("traj-" in p.stem for p in pngs)
    for png in pngs:
        width_in, sizes, maths = _svg_text_sizes(png.with_suffix(".svg"))
        assert sizes and min(sizes) >= plots.MIN_FONT_PT - 1e-6, (png.name, sorted(set(sizes)))
        assert width_in <= plots.PAGE_WIDTH_IN + 0.5, (png.name, width_in)
        assert not maths, (png.name, maths)
        info = html.png_info(png)                 # the PNG records the same smallest size
        assert info.min_font_pt >= plots.MIN_FONT_PT
        assert info.width_in == pytest.approx(width_in, abs=0.05)


def test_adapters_that_agree_stay_visible(rep, tmp_path):
    """Each adapter's line differs in style, width, marker and size, the first two in fill
    too; the larger marker
    lies below, so two equal lines show one marker inside the other; the caption names the
    styles and the methods whose adapters coincide."""
    styles = plots.adapter_styles(["numpy", "gtsam", "g2o", "ceres"])
    kws = [plots.line_style(st, "#000000") for st in styles.values()]
    keys = [(k["linestyle"], k["linewidth"], k["marker"], k["markersize"]) for k in kws]
    for i, a in enumerate(keys):
        for b in keys[i + 1:]:
            assert all(x != y for x, y in zip(a, b)), (a, b)
    first, second = kws[0], kws[1]            # the two of a two-adapter report
    assert first["markerfacecolor"] == "none" and second["markerfacecolor"] == "#000000"
    assert first["markersize"] > 2 * second["markersize"] and first["zorder"] < second["zorder"]
    same = plots.coinciding(rep.cells, DS, "ate_median_m")
    cells = rep.cells[rep.cells["method"] == "l2"]
    assert "l2" in same                     # numpy and gtsam agree on L2's optimum
    assert set(cells["adapter"]) == {"numpy", "gtsam"}
    captions = [cap for _, cap in report.figures(rep, tmp_path)[DS]]
    ate = next(c for c in captions if "median ATE vs outlier ratio" in c)
    assert "gtsam: solid thick line, large hollow circles" in ate
    assert "numpy: dashed line, small filled squares" in ate
    assert f"{', '.join(same)}: the adapters agree within 1 %" in ate


def _hue_name(hex_color: str) -> str:
    """The everyday name of a colour's hue (the words captions use)."""
    import colorsys

    import matplotlib.colors as mcolors

    h, s, v = colorsys.rgb_to_hsv(*mcolors.to_rgb(hex_color))
    if v < 0.2:
        return "black"
    if s < 0.15:
        return "grey"
    deg = h * 360
    for name, top in (("red", 15), ("orange", 45), ("yellow", 70), ("green", 170),
                      ("cyan", 195), ("blue", 250), ("purple", 290), ("pink-purple", 345)):
        if deg < top:
            return name
    return "red"


def test_trajectory_captions_name_the_drawn_colours(rep, sweep_store, tmp_path):
    """The trajectory caption's colour words are the hues the overlay draws (rejected
    loop closures are vermillion, an orange: never called red)."""
    import re

    with Store(sweep_store) as st:
        figs = report.figures(rep, tmp_path, store=st)
    (png, cap), *_ = [(p, c) for p, c in figs[DS] if p.stem.startswith("traj-")]
    words = {"reference": r"reference \(([\w-]+)\)", "estimate": r"estimate \(([\w-]+),",
             "accepted": r"accepted ([\w-]+),", "rejected": r"rejected ([\w-]+),",
             "false accept": r"false accepts\) thick ([\w-]+)"}
    drawn = {"reference": plots.REFERENCE, "estimate": plots.ESTIMATE,
             "accepted": plots.ACCEPTED, "rejected": plots.REJECTED,
             "false accept": plots.FALSE_ACCEPT}
    svg = png.with_suffix(".svg").read_text().lower()
    for cls, pattern in words.items():
        said = re.search(pattern, cap).group(1)
        assert said == _hue_name(drawn[cls]), (cls, said, drawn[cls])
    assert f"stroke: {plots.REJECTED.lower()}" in svg   # the run rejected loop closures


def test_precision_recall_render_alike_on_every_adapter(rep):
    """L2 (which weighs every loop closure 1, and every adapter records it so) reads the
    same on NumPy and GTSAM: precision undefined (–, never 0), recall and F1 0 with
    outliers, all three undefined on the clean graph."""
    detection = next(t for t in rep.tables[DS] if t.anchor.endswith("-detection"))
    rows = {r[0]: r[1:] for r in detection.rows}
    assert rows["l2 @ numpy"] == rows["l2 @ gtsam"] == [
        "– / – / –", "– / 0.00 / 0.00", "– / 0.00 / 0.00"]
    for row in detection.rows:
        for cell in row[1:]:
            assert cell.count(" / ") == 2, cell      # one layout, whatever is undefined
    l2 = rep.cells[(rep.cells["method"] == "l2") & (rep.cells["level"] == "clean")]
    assert set(l2["precision"]) == {None} and set(l2["recall"]) == {None}


def test_ate_cells_are_compact_and_quote_a_ci_from_five_seeds(sweep_store, tmp_path):
    """A cell reads ``median (IQR)``; the bootstrap CI of the median joins it only from
    5 seeds (here gnc-tls @ numpy at R 0.2 with 5 seeds, every other cell with 1 or 2)."""
    import re

    path = tmp_path / "rbench.sqlite"
    with Store(sweep_store) as src, Store(path) as dst:
        recs = src.records()
        for r in recs:
            dst.put(r, sweep="five")
        (base,) = [r for r in recs if (r.method, r.adapter) == ("gnc-tls", "numpy")
                   and (r.spec["outliers"] or {}).get("ratio") == 0.2
                   and r.spec["outliers"]["seed"] == 0]
        ates = [r.ate_trans_m for r in recs if (r.method, r.adapter) == ("gnc-tls", "numpy")
                and (r.spec["outliers"] or {}).get("ratio") == 0.2]
        for seed in (2, 3, 4):
            spec = {**base.spec, "outliers": {**base.spec["outliers"], "seed": seed}}
            ate = base.ate_trans_m * (1 + 0.01 * seed)
            ates.append(ate)
            dst.put(base.replace(spec=spec, spec_hash=record.spec_hash(spec),
                                 ate_trans_m=ate), sweep="five")
        rep5 = report.build(dst)
    ate_table = rep5.tables[DS][0]
    col = next(i for i, h in enumerate(ate_table.header) if h.startswith("R 0.2"))
    rows = {r[0]: r for r in ate_table.rows}
    lo, hi = min(ates), max(ates)
    q25, q75 = np.percentile(ates, [25, 75])
    (c,) = rep5.cells[(rep5.cells["method"] == "gnc-tls") & (rep5.cells["adapter"] == "numpy")
                      & (rep5.cells["level"] == "ratio=0.2")].to_dict("records")
    assert c["finished"] == 5 and c["ate_median_m"] == pytest.approx(np.median(ates))
    assert c["ate_iqr_m"] == pytest.approx(q75 - q25)
    assert lo <= c["ate_ci95_lo_m"] <= c["ate_ci95_hi_m"] <= hi       # resampling order aside
    five = rows["gnc-tls @ numpy"][col]
    assert five == (f"{c['ate_median_m']:.3g} "
                    f"({tables.spread_text(c['ate_median_m'], c['ate_iqr_m'])}) "
                    f"[{c['ate_ci95_lo_m']:.3g}–{c['ate_ci95_hi_m']:.3g}]")
    two = rows["gnc-tls @ gtsam"][col]
    assert re.fullmatch(r"[\d.]+ \([\d.]+\)", two), two              # no CI from 2 seeds
    assert re.fullmatch(r"[\d.]+", rows["l2 @ numpy"][1])          # clean: one run
    assert "IQR" not in five and "CI" not in five
    assert "at least 5 seeds" in ate_table.title
    assert tables.spread_text(0.249, 5.6e-17) == "0.000"         # not 5.6e-17
    assert tables.spread_text(13.4, 4.0) == "4.0" and tables.spread_text(3.27, 3e-5) == "0.00"


def _tex_structure(tex: str, folder: Path) -> None:
    """A whole booktabs document whose figures are PDFs that exist."""
    import re

    assert tex.startswith("%") and "\\documentclass" in tex
    assert tex.index("\\begin{document}") < tex.rindex("\\end{document}")
    assert tex.rstrip().endswith("\\end{document}")
    for pkg in ("booktabs", "graphicx", "array"):
        assert f"\\usepackage{{{pkg}}}" in tex
    n = tex.count("\\begin{tabular}")
    assert n >= 6 and n == tex.count("\\end{tabular}") == tex.count("\\toprule") \
        == tex.count("\\midrule") == tex.count("\\bottomrule")
    assert tex.count("\\begin{table}") == tex.count("\\end{table}") == n
    assert tex.count("{") - tex.count("\\{") == tex.count("}") - tex.count("\\}")
    assert tex.isascii()                                  # pdflatex without inputenc
    graphics = re.findall(r"\\includegraphics\[[^]]*\]\{([^}]*)\}", tex)
    assert len(graphics) >= 7 and all(g.endswith(".pdf") for g in graphics), graphics
    for g in graphics:
        assert (folder / g).read_bytes().startswith(b"%PDF"), g
    assert ".png" not in tex


def test_latex_is_a_compilable_document_with_pdf_figures(sweep_store, tmp_path):
    out = tmp_path / "tex"
    cli("report", "--store", sweep_store, "--format", "latex", "-o", out)
    tex = (out / "report.tex").read_text()
    _tex_structure(tex, out)
    pdflatex = shutil.which("pdflatex")
    if pdflatex is None:
        msg = ("pdflatex is not installed (make latex, or apt-get install "
               "texlive-latex-recommended, to compile the report); the document's structure "
               "was checked")
        if os.environ.get("RBENCH_REQUIRE_DATA") == "1":       # CI: make test installs it
            pytest.fail(msg)
        pytest.skip(msg)
    import subprocess

    r = subprocess.run([pdflatex, "-interaction=nonstopmode", "-halt-on-error", "report.tex"],
                       cwd=out, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-3000:]
    assert (out / "report.pdf").read_bytes().startswith(b"%PDF")


@pytest.fixture(scope="session")
def clean_start_store(tmp_path_factory):
    """Real runs on the default dataset's clean graph from its odometry start: DCS rejects
    hundreds of true loop closures there, Huber a few, L2 none."""
    from rbench import api

    path = tmp_path_factory.mktemp("clean-start") / "rbench.sqlite"
    with Store(path) as st:
        for m in ("l2", "huber", "dcs"):
            st.put(api.run(api.RunSpec(method=api.MethodSpec.parse(m))).record, sweep="start")
    return path


def test_the_report_says_why_a_robust_method_rejects_a_clean_graph(clean_start_store,
                                                                  monkeypatch):
    """The tables mark a method that rejects more than START_GATE_SHARE of a clean graph's
    loop closures from a start that puts more than that share outside the gate, and say
    why and what to do (the run's own hint); the threshold is the run hint's."""
    from rbench.run import hints

    with Store(clean_start_store) as st:
        (dcs,) = st.records(method="dcs")
        rep_ = report.build(st)
    share = (dcs.tp + dcs.fp) / dcs.loop_closures
    assert share > hints.START_GATE_SHARE and dcs.init_true_loops_over_gate > share
    ds = rep_.datasets[0]
    for t in rep_.tables[ds]:
        rows = {r[0] for r in t.rows}
        assert f"dcs @ numpy {tables.START_MARK}" in rows and "huber @ numpy" in rows
        (note,) = [n for n in t.notes if n.startswith(tables.START_MARK)]
        assert f"{share:.0%} of the clean graph's loop closures rejected" in note
        assert f"{dcs.init_true_loops_over_gate:.0%}" in note
        assert "--init robust-chordal" in note and "robust-start" in note
    monkeypatch.setattr(hints, "START_GATE_SHARE", share + 0.01)    # one threshold
    with Store(clean_start_store) as st:
        again = report.build(st)
    assert not any(tables.START_MARK in n for t in again.tables[ds] for n in t.notes)


def test_rendering_shows_its_progress_on_stderr(sweep_store, tmp_path, monkeypatch):
    """Issue 23: report rendering is no longer silent -- each dataset's figures and the page
    are named on stderr (off a terminal once a step lasts; here at once), never on stdout;
    --quiet silences it."""
    from rbench.cli import progress as progress_mod

    monkeypatch.setattr(progress_mod, "QUIET_S", 0.0)
    r = cli("report", "--store", sweep_store, "--format", "md", "-o", tmp_path / "a")
    assert f"rbench: drawing the figures of {DS} (1 of 1 datasets)" in r.stderr
    assert "rbench: writing report.md" in r.stderr
    assert "drawing" not in r.stdout and f"wrote {tmp_path / 'a' / 'report.md'}" in r.stdout
    r = cli("report", "--store", sweep_store, "--format", "md", "-o", tmp_path / "b", "-q")
    assert r.stderr == ""


def test_the_time_table_adds_the_start_and_the_pre_filter(sweep_store, tmp_path):
    """A method with its own initial guess (not the file's) or a PCM pre-filter spends time
    outside its solver time: the Solver time cell adds both (medians over the finished
    runs), with a note saying so; a method from the file's start adds nothing."""
    path = tmp_path / "rbench.sqlite"
    with Store(sweep_store) as src, Store(path) as dst:
        for e in src.entries():
            r = e.record
            seed = (r.spec.get("outliers") or {}).get("seed") or 0
            if r.method == "gnc-tls" and r.adapter == "numpy":
                r = r.replace(init="robust-chordal", init_time_s=1.0 + seed)
            if r.method == "huber" and r.adapter == "numpy":
                r = r.replace(prefilter_time_s=0.25, init_time_s=9.0)    # file start: not added
            dst.put(r, key=e.key, sweep="timed")
        rep = report.build(dst)
    table = next(t for t in rep.tables[DS] if t.title.endswith("Solver time (median, s) / "
                                                                  "iterations (median)"))
    rows = {row[0]: row[1:] for row in table.rows}
    own = "gnc-tls(init=robust-chordal) @ numpy"       # a variant: named by its start
    assert all(c.endswith("+ start 1.5 s") for c in rows[own][1:])           # seeds 0, 1
    assert rows[own][0].endswith("+ start 1 s")                     # clean
    assert all(c.endswith("+ PCM 0.25 s") and "start" not in c for c in rows["huber @ numpy"])
    assert not any("+" in c for c in rows["l2 @ numpy"] + rows["gnc-tls(init=file) @ gtsam"])
    assert tables.TIME_NOTE in table.notes
    assert not any(tables.TIME_NOTE in t.notes for t in rep.tables[DS] if t is not table)

"""``rbench results list | show | export``: the runs in the result store."""
from __future__ import annotations

import json

import click

from rbench.cli.options import PATH, open_store, store_option
from rbench.errors import ConfigError
from rbench.output import atomic_output, check_target, check_writable


@click.group()
def results():
    """List, show and export the runs in the result store (SQLite, default
    results/rbench.sqlite).  Filters take one value each and can be repeated."""


def store_options(f):
    """--store and the filters shared by `results list` and `results export`."""
    for name in ("status", "adapter", "method", "dataset", "sweep"):
        f = click.option(f"--{name}", multiple=True, help=f"Only runs with this {name} "
                         "(repeat for several).")(f)
    return store_option(f)


def _filters(sweep, dataset, method, adapter, status) -> dict:
    return {k: list(v) for k, v in (("sweep", sweep), ("dataset", dataset), ("method", method),
                                    ("adapter", adapter), ("status", status)) if v}


@results.command("list")
@store_options
@click.option("--json", "as_json", is_flag=True,
              help="Print a JSON list of {key, sweeps, artifacts, stored_at_utc, record}.")
def results_list(store_path, sweep, dataset, method, adapter, status, as_json):
    """Table of stored runs: key prefix, dataset, outliers (the count n and the ratio R =
    n / loop closures; - without labels), method, adapter, status, ATE (translation RMSE,
    m) and the run's total time (s), in the order they were stored."""
    from rbench import api

    with open_store(store_path) as store:
        entries = store.entries(**_filters(sweep, dataset, method, adapter, status))
    if as_json:
        click.echo(json.dumps([{"key": e.key, "sweeps": list(e.sweeps),
                                "artifacts": list(e.artifact_names),
                                "stored_at_utc": e.stored_at_utc, "record": e.record.to_dict()}
                               for e in entries], indent=1))
        return
    if not entries:
        click.echo("no runs")
        return
    head = ["key", "dataset", "outliers", "R", "method", "adapter", "status", "ate_m",
            "time_s"]
    cells = [head] + [
        [e.key[:12], e.record.dataset, _cell(e.record.outliers),
         api.ratio_text(e.record.outlier_ratio), e.record.method,
         e.record.adapter, e.record.status, _cell(e.record.ate_trans_m, "{:.4f}"),
         _cell(e.record.total_time_s, "{:.2f}")] for e in entries]
    widths = [max(len(row[i]) for row in cells) for i in range(len(head))]
    for row in cells:
        click.echo("  ".join(v.ljust(w) for v, w in zip(row, widths)).rstrip())


def _cell(v, fmt="{}") -> str:
    return "-" if v is None else fmt.format(v)


@results.command("show")
@click.argument("key")
@store_option
def results_show(key, store_path):
    """The full record of the run KEY (a key or a unique prefix of one) as JSON."""
    with open_store(store_path) as store:
        rec = store.get(key)
    click.echo(json.dumps(rec.to_dict(), indent=1))


EXTENSIONS = {".csv": "csv", ".parquet": "parquet", ".pq": "parquet", ".jsonl.gz": "jsonl"}


def _format_of(output) -> str | None:
    name = output.name.lower()
    return next((f for ext, f in EXTENSIONS.items() if name.endswith(ext)), None)


@results.command("export")
@click.option("-o", "--output", type=PATH, required=True,
              help="The file to write: a regular file (replaced atomically) or a new path.")
@click.option("--format", "fmt", type=click.Choice(["csv", "parquet", "jsonl"]), default=None,
              help="Default: from the extension (.csv; .parquet or .pq; .jsonl.gz, the "
              "archive `rbench results import` reads back).")
@click.option("--artifacts", "artifacts_of", multiple=True, metavar="KEY",
              help="jsonl: also keep this run's files (key or prefix; repeat), e.g. the "
              "runs whose trajectories a report draws.")
@store_options
def results_export(output, fmt, artifacts_of, store_path, sweep, dataset, method, adapter,
                   status):
    """Write the matching runs as CSV or Parquet (pandas; Parquet through pyarrow): one row
    per run, one column per record field plus key, artifact_names and stored_at_utc;
    dict and tuple fields (spec, versions, warnings, extra) as JSON text.  Or as a results
    archive (jsonl: gzip-compressed JSON lines, one whole record per run with its key and
    sweeps), which `rbench results import` turns back into a store."""
    from rbench import api

    check_writable(check_target(output, "-o"), "-o")
    fmt = fmt or _format_of(output)
    if fmt is None:
        raise ConfigError(f"cannot tell the format of {output} from its extension: "
                          "give --format csv, parquet or jsonl")
    if artifacts_of and fmt != "jsonl":
        raise ConfigError(f"--artifacts: only a jsonl archive keeps run files, not {fmt}")
    filters = _filters(sweep, dataset, method, adapter, status)
    with open_store(store_path) as store:
        if fmt == "jsonl":
            with atomic_output(output, "-o") as tmp:
                n = api.export_runs(store, tmp, artifacts_of, **filters)
            click.echo(f"exported {n} runs to {output} ({fmt})")
            return
        df = store.dataframe(**filters)
    with atomic_output(output, "-o") as tmp:
        if fmt == "csv":
            df.to_csv(tmp, index=False)
        else:
            df.to_parquet(tmp, index=False, engine="pyarrow")
    click.echo(f"exported {len(df)} runs to {output} ({fmt})")


@results.command("import")
@click.argument("archive", type=PATH)
@store_option
def results_import(archive, store_path):
    """Put the runs of ARCHIVE (a `rbench results export` .jsonl.gz file) into the store
    (created if missing), with their keys, sweeps and files; runs the store has already
    stay as they are, so a sweep run on it afterwards resumes where the archive ends."""
    from rbench import api
    from rbench.cli.sweep import create_store

    if not archive.is_file():
        raise ConfigError(f"{archive}: no such archive file")
    api.check_archive(archive)           # before a store is created for it
    with create_store(store_path) as store:
        added, kept = api.import_runs(store, archive)
    click.echo(f"imported {added} runs from {archive} into {store.path} "
               f"({kept} already stored)")

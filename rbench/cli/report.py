"""``rbench report``: tables, figures and an HTML page from the result store."""
from __future__ import annotations

import click

from rbench.cli.options import PATH, open_store, store_option
from rbench.cli.progress import StageProgress
from rbench.output import all_or_nothing, check_folder, check_writable, guard


@click.command()
@click.option("--sweep", default=None, help="The sweep to report (default: the latest one).")
@store_option
@click.option("--filter", "filters", multiple=True, metavar="KEY=VALUE",
              help="Only runs with KEY (dataset, method, adapter, status, ratio, count, seed, "
              "model, init) = VALUE (ratio: R as asked, or of the solved graph; count: as "
              "asked); repeat (same key: any of, different keys: all of).")
@click.option("--format", "fmt", type=click.Choice(["md", "csv", "html", "latex"]),
              default="html", show_default=True,
              help="html: one self-contained page; latex: a pdflatex document (booktabs "
              "tables, PDF figures).")
@click.option("-o", "--output", "output_dir", type=PATH,
              default=None, help="Output folder (default: <store dir>/report/<sweep>).")
@click.option("--compare", nargs=2, default=None, metavar="A B",
              help="Paired comparison of two methods (METHOD or METHOD@ADAPTER) on the same "
              "instances: win/loss counts and a sign test.")
@click.option("--trajectory", "trajectories", multiple=True, metavar="KEY",
              help="Draw this run's trajectory overlay (key or prefix; repeat). Default: per "
              "dataset the summary's winner and L2 at the highest outlier level.")
@click.option("--success-factor", type=float, default=2.0, show_default=True,
              help="Success: ATE <= max(FACTOR x clean-L2 ATE, FLOOR).")
@click.option("--success-floor", type=float, default=0.05, show_default=True,
              help="The success bound's absolute floor (m).")
@click.option("--no-plots", is_flag=True, help="Tables only.")
@click.option("-q", "--quiet", is_flag=True,
              help="No progress on stderr (each dataset's figures, the page).")
def report(sweep, store_path, filters, fmt, output_dir, compare, trajectories, success_factor,
           success_floor, no_plots, quiet):
    """Tables, figures and one HTML page from the result store (docs/reports.md)."""
    from rbench import api

    if output_dir is not None:
        check_writable(check_folder(output_dir, "-o"), "-o")   # before the report is built
    with open_store(store_path) as store:
        rep = api.report(store, sweep, filters, success_factor, success_floor, compare)
        keys = [store.resolve(k) for k in trajectories]
        out = output_dir or api.report_folder(store.path, rep.sweep)
        with guard(out, "-o" if output_dir else ""), all_or_nothing(out), \
                StageProgress(enabled=not quiet) as progress:
            written = api.write_report(rep, out, fmt, plots=not no_plots,
                                       trajectories=keys, store=store, progress=progress)
    if rep.sign_test is not None:
        click.echo(rep.sign_test.text(*compare))
    for p in written:
        click.echo(f"wrote {p}")

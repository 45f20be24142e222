"""``rbench check``: the CI regression check against a committed baseline."""
from __future__ import annotations

import sys
from pathlib import Path

import click

from rbench.cli.options import PATH, progress
from rbench.output import atomic_write, check_parents, check_target


@click.command(help="CI regression check: run a small fixed sweep (CONFIG's runs, each "
                    "repeated) and compare status, iterations, cost, ATE, precision/recall, "
                    "the rejected loop closures and the solver time (in yardsticks, per run "
                    "and per adapter) with a committed baseline, both ways: any move beyond "
                    "its tolerance fails, better or worse (docs/check.md).  "
                    "Exit 0: no change; 4: a change the baseline does not know (accept it "
                    "with --update); 1: a user error (bad config, missing baseline).")
@click.option("--config", default="ci", show_default=True,
              help="Check config: a file or a shipped name (configs/NAME.toml).")
@click.option("--baseline", type=PATH,
              default=Path("results/baseline.json"), show_default=True,
              help="The baseline JSON to compare with (or write, with --update).")
@click.option("--update", is_flag=True, help="Rewrite the baseline from this run and print "
              "what changed against the old one.")
@click.option("--markdown", type=PATH, default=None,
              help="Also write the report as Markdown (a pull-request comment).")
@click.option("--junit", type=PATH, default=None,
              help="Also write JUnit XML: one testcase per run, a failure per regression.")
@click.option("--jobs", type=int, default=None,
              help="Runs in parallel (default: the config's check.jobs).")
@click.option("--store", "store_path", type=PATH,
              default=None, help="Keep the runs in this result store (every run redone per "
              "repeat; default: a temporary store per repeat).")
def check(config, baseline, update, markdown, junit, jobs, store_path):
    from rbench import api

    for flag, path in (("--markdown", markdown), ("--junit", junit),
                       ("--baseline", baseline if update else None)):
        if path is not None:
            check_target(path, flag)
    if store_path is not None:
        check_parents(store_path, "--store")

    def each_repeat(repeat, repeats, runs):
        click.echo(f"check: repeat {repeat + 1} of {repeats}: {runs} runs", err=True)
        return progress(runs)

    result = api.check(config, baseline, update, jobs, store_path, each_repeat)
    click.echo(api.render_check(result, "text", colour=sys.stdout.isatty()))
    for flag, path, fmt in (("--markdown", markdown, "markdown"), ("--junit", junit, "junit")):
        if path is not None:
            atomic_write(path, api.render_check(result, fmt), flag)
            click.echo(f"wrote {path}")
    sys.exit(result.exit_status)

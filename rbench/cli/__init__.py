"""The ``rbench`` command line.  Each command parses options, calls one :mod:`rbench.api`
function and renders its result; errors rbench raises on purpose print as one line and
exit 1.  One module per command (or command group); the options several share are in
:mod:`rbench.cli.options`."""
from __future__ import annotations

import sys

import click

from rbench import __version__
from rbench.cli import (check, convert, crosscheck, datasets, inject, methods, report, results,
                        run, sweep, thresholds)
from rbench.errors import RbenchError


class _Group(click.Group):
    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except RbenchError as exc:
            click.echo(f"rbench: error: {exc}", err=True)
            sys.exit(1)


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="rbench")
def main():
    """rbench: like-for-like benchmarks of robust pose-graph back-ends.

    Datasets are named registry variants (see `rbench datasets list`), `synthetic:`
    generator specs, or file paths (g2o, TORO, iSAM).  Units: metres and radians in files;
    thresholds in whitened sigma units.  Public datasets are looked for in the directories
    of RBENCH_DATA_PATH, the gtsam wheel and the download cache (RBENCH_CACHE).
    """


for command in (datasets.datasets, convert.convert, inject.inject, run.run,
                thresholds.thresholds, methods.methods, crosscheck.crosscheck, sweep.sweep,
                check.check, results.results, report.report):
    main.add_command(command)

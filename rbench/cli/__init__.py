"""The ``rbench`` command line.  Each command parses options, calls one :mod:`rbench.api`
function and renders its result; errors rbench raises on purpose print as one line and
exit 1.  One module per command (or command group); the options several share are in
:mod:`rbench.cli.options`."""
from __future__ import annotations

import re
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
            cmd = self.get_command(ctx, ctx.invoked_subcommand or "")
            click.echo(f"rbench: error: {flag_names(str(exc), cmd)}", err=True)
            sys.exit(1)


def _option_strings(cmd) -> set[str]:
    """Every option string of ``cmd`` (and of its subcommands, for a group)."""
    if cmd is None:
        return set()
    out = {o for p in cmd.params if isinstance(p, click.Option) for o in p.opts}
    for sub in getattr(cmd, "commands", {}).values():
        out |= _option_strings(sub)
    return out


def flag_names(message: str, cmd) -> str:
    """``message`` with the spec field names it uses written as ``cmd``'s flags (a user of
    the command line gave ``--max-iterations``, not ``max_iterations``): a field whose
    flag ``--field-name`` the command has -- any such name with an underscore, and the
    message's first word (``timeout must be positive``)."""
    flags = _option_strings(cmd)

    def flag(m: re.Match) -> str:
        word = m.group(0)
        f = "--" + word.replace("_", "-")
        return f if f in flags and ("_" in word or m.start() == 0) else word
    return re.sub(r"(?<![\w./:'\"-])[a-z][a-z0-9]*(?:_[a-z0-9]+)*(?![\w'\"-])", flag, message)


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

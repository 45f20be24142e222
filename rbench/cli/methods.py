"""``rbench methods``: which method runs on which adapter."""
from __future__ import annotations

import json

import click

from rbench import api


@click.command(help="Which method runs on which adapter (installed back-ends, plugins "
                    "included), and why not where it does not.")
@click.option("--json", "as_json", is_flag=True, help="Print JSON instead of a table.")
def methods(as_json):
    table = api.methods_matrix()
    names = list(table)
    if as_json:
        click.echo(json.dumps(table, indent=1))
        return
    adapters = list(next(iter(table.values()), {}))
    width = max([14] + [len(n) for n in names])
    click.echo(f"{'method':<{width}} " + " ".join(f"{a:<7}" for a in adapters))
    reasons: dict[str, int] = {}
    for n in names:
        cells = []
        for a in adapters:
            c = table[n][a]
            if c == "yes":
                cells.append(f"{'yes':<7}")
            else:
                ref = reasons.setdefault(c[4:], len(reasons) + 1)
                cells.append(f"{'no [' + str(ref) + ']':<7}")
        click.echo(f"{n:<{width}} " + " ".join(cells))
    for why, ref in reasons.items():
        click.echo(f"[{ref}] {why}")

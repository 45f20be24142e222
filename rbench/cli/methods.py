"""``rbench methods``: each method's reference algorithm, and how each adapter runs it."""
from __future__ import annotations

import json
import textwrap

import click

#: how a cell reads in the text table
SHORT = {"native": "native", "outer-loop": "loop"}


@click.command(help="Every method name: the one algorithm it stands for on every adapter "
                    "(with its source), and how each installed adapter runs it -- native "
                    "(the library's own solve), loop (rbench's outer loop around the "
                    "library's solve) or no (and why).  Presets: a method with its start.")
@click.option("--json", "as_json", is_flag=True, help="Print JSON instead of a table.")
@click.option("--pcm", "with_pcm", is_flag=True,
              help="List every pcm+<method> row (each runs where <method> runs).")
def methods(as_json, with_pcm):
    from rbench import api

    table = api.methods_table()
    if as_json:
        click.echo(json.dumps(table, indent=1))
        return
    rows = {n: r for n, r in table["methods"].items() if with_pcm or not n.startswith("pcm+")}
    adapters = list(next(iter(rows.values()))["adapters"]) if rows else []
    width = max([14] + [len(n) for n in rows])
    click.echo(f"{'method':<{width}} " + " ".join(f"{a:<7}" for a in adapters))
    reasons: dict[str, int] = {}
    for n, r in rows.items():
        cells = []
        for a in adapters:
            c = r["adapters"][a]
            if c in SHORT:
                cells.append(f"{SHORT[c]:<7}")
            else:
                ref = reasons.setdefault(c[4:], len(reasons) + 1)
                cells.append(f"{'no [' + str(ref) + ']':<7}")
        click.echo(f"{n:<{width}} " + " ".join(cells))
    if not with_pcm:
        click.echo("pcm+<method>: PCM's pre-filter, then <method>; runs where <method> runs "
                   "(--pcm lists them)")
    click.echo("\nReference algorithms (one per name, on every adapter):")
    for n, r in rows.items():
        if n.startswith("pcm+"):
            continue
        click.echo(textwrap.fill(f"{n}: {r['algorithm']} [{r['source']}]", 100,
                                 subsequent_indent="    "))
    click.echo("\nPresets (a method with the start it is meant for; the record keeps both):")
    for n, p in table["presets"].items():
        guard = (f" (guarded: else --method {p['fallback']} from the file's start)"
                 if p.get("fallback") else "")
        click.echo(textwrap.fill(f"{n} = --method {p['method']} --init {p['init']}{guard}: "
                                 f"{p['about']}", 100, subsequent_indent="    "))
    click.echo("")
    for why, ref in reasons.items():
        click.echo(f"[{ref}] {why}")

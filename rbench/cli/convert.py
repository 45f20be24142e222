"""``rbench convert``: one graph file to another format."""
from __future__ import annotations

import click

from rbench.cli.options import PATH, read_kw, read_options
from rbench.output import atomic_output, check_target, check_writable


@click.command()
@click.argument("source")
@click.argument("target", type=PATH)
@click.option("--format", "fmt", type=click.Choice(["g2o", "toro"]), default=None,
              help="Output format.  Default: from TARGET's extension (.g2o, .graph).")
@read_options
def convert(source, target, fmt, **read):
    """Convert SOURCE (file or dataset name) to TARGET (g2o or TORO).  Information is
    converted through rbench's tangent convention, so g2o's quaternion-part rotation
    information and TORO's entry order come out right."""
    from rbench import api

    fmt = api.graph_format(check_writable(check_target(target, "TARGET"), "TARGET"), fmt)
    g = api.load_graph(source, read_kw(**read))
    with atomic_output(target, "TARGET") as tmp:
        api.write_graph(g, tmp, fmt)
    click.echo(f"wrote {target}: {g.n_poses} poses, {g.n_edges} edges")

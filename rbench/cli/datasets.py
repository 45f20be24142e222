"""``rbench datasets list | info | fetch``: the registered datasets."""
from __future__ import annotations

import json

import click

from rbench.cli.options import INIT_HELP, percent, read_kw, read_options


@click.group()
def datasets():
    """List, inspect and fetch registered datasets."""


@datasets.command("list")
@click.option("--json", "as_json", is_flag=True, help="Print JSON instead of a table.")
def datasets_list(as_json):
    """Table of registered dataset variants: name, dimension, poses, edges, loop closures
    (edges whose ids differ by more than one), ground truth, and where the file is
    available here (data-path, gtsam, cache, generated, fetchable, missing)."""
    from rbench import api

    rows = api.datasets()
    if as_json:
        click.echo(json.dumps(rows, indent=2))
        return
    cols = ["name", "dim", "poses", "edges", "loops", "ground_truth", "available"]
    heads = ["name", "dim", "poses", "edges", "loops", "gt", "available"]
    cells = [[("-" if r[c] is None else str(r[c])) for c in cols] for r in rows]
    w = [max(len(h), *(len(c[i]) for c in cells)) for i, h in enumerate(heads)]
    right = {1, 2, 3, 4}
    fmt = lambda vals: "  ".join(v.rjust(w[i]) if i in right else v.ljust(w[i])  # noqa: E731
                                 for i, v in enumerate(vals)).rstrip()
    click.echo(fmt(heads))
    for c in cells:
        click.echo(fmt(c))


@datasets.command("info")
@click.argument("dataset")
@click.option("--json", "as_json", is_flag=True, help="Print JSON instead of text.")
@click.option("--init", "init", default="file", show_default=True, help=INIT_HELP)
@click.option("--outliers", "ratio", type=float, default=None,
              help="Difficulty with this ratio of random outliers injected (seed --seed).")
@click.option("--seed", type=int, default=0, show_default=True, help="Outlier seed.")
@read_options
def datasets_info(dataset, as_json, init, ratio, seed, **read):
    """Load DATASET (a registry name, synthetic:GEN?k=v&..., or a file path) and print
    its counts, format, reader decisions, provenance and difficulty from --init: the
    initial ATE and the fractions of true loop closures (and injected outliers) outside
    the chi2(0.99) gate there."""
    from rbench import api

    outl = None if ratio is None else api.OutlierSpec(ratio=ratio, seed=seed)
    info = api.dataset_info(dataset, init, outl, read_kw(**read))
    if as_json:
        click.echo(json.dumps(info, indent=2, default=str))
        return
    for k in ("name", "dim", "poses", "edges", "odometry", "loop_closures", "outliers",
              "ground_truth"):
        click.echo(f"{k:14s} {info[k]}")
    m = info["meta"]
    for k in ("source", "format", "toro_dialect", "initial_guess", "skipped_tags",
              "information_repaired", "information_defaulted", "equiv", "vertigo", "sha256",
              "generator"):
        if k in m:
            click.echo(f"{k:14s} {m[k]}")
    if "ground_truth" in m:
        click.echo(f"{'gt source':14s} {m['ground_truth']}")
    for k in ("origin", "notes"):
        if info.get(k):
            click.echo(f"{k:14s} {info[k]}")
    d = info["difficulty"]
    ate = "-" if d.get("initial_ate_trans_m") is None else \
        f"{d['initial_ate_trans_m']:.4g} m (vs {d['reference']})"
    click.echo(f"{'start':14s} {d['init']} ({d['init_time_s']:.3f} s): ATE {ate}")
    click.echo(f"{'over gate':14s} {percent(d['init_true_loops_over_gate'])} of true loop "
               f"closures, {percent(d['init_outliers_over_gate'])} of outliers "
               f"(r^T Omega r > chi2({d['gate_prob']}, dof))")


@datasets.command("fetch")
@click.argument("dataset")
@click.option("--force", is_flag=True, help="Download again even if cached.")
def datasets_fetch(dataset, force):
    """Download DATASET (and its ground truth) into the cache, verifying sha256."""
    from rbench import api

    for p in api.fetch_dataset(dataset, force=force):
        click.echo(str(p))

"""``rbench crosscheck``: the same runs through every back-end, against the NumPy engine."""
from __future__ import annotations

import json

import click

from rbench.cli.options import (RATIO_HELP, gnc_schedule_option, model_option, read_kw,
                                read_options)


@click.command(help="Run the same methods on the same corrupted instance through every "
                    "back-end and print how far each library lands from the NumPy engine run "
                    "in that library's residual convention (dpose_m, drot_deg: largest pose "
                    "difference; ate_between_m: aligned RMSE between the two; cost_rel; "
                    "inliers_differ: loop closures classified differently at weight 0.5) and "
                    "in rbench's own (dpose_m_log).  l2 runs on the clean graph.  A run that ends "
                    "at another cost than its baseline (same start, same objective: a "
                    "different minimum) or classifies loop closures differently is listed "
                    "below the table as 'disagrees'.  " + RATIO_HELP)
@click.option("--dataset", default="manhattan2d-1k", show_default=True)
@click.option("--outliers", "ratio", type=float, default=0.1, show_default=True,
              help="Outlier ratio R.")
@click.option("--seed", type=int, default=0, show_default=True)
@model_option()
@click.option("--methods", "method_names", default="l2,huber,cauchy,gnc-tls",
              show_default=True, help="Comma-separated method names.")
@click.option("--adapters", "adapter_names", default=None,
              help="Comma-separated adapters (default: every available one).")
@gnc_schedule_option(None, "Run every GNC method as this schedule's variant (fast: "
                           "gnc-tls-fast, ...; GTSAM runs the reference only).  Default: each "
                           "method's own (gnc-tls: the reference, GTSAM's GncOptimizer).")
@click.option("--json", "as_json", is_flag=True, help="Print the rows as JSON.")
@read_options
def crosscheck(dataset, ratio, seed, model, method_names, adapter_names, gnc_schedule,
               as_json, **read):
    from rbench import api

    rows = api.crosscheck(dataset, api.outlier_spec(model, ratio=ratio, seed=seed),
                          [m.strip() for m in method_names.split(",")],
                          None if adapter_names is None else
                          [a.strip() for a in adapter_names.split(",")],
                          gnc_schedule=gnc_schedule, read=read_kw(**read))
    first = rows[0].record
    if as_json:
        click.echo(json.dumps([r.to_dict() for r in rows], indent=1))
        return
    worst = max((r.record for r in rows), key=lambda rec: rec.outliers or 0)
    click.echo(f"{first.graph_name}: {first.poses} poses, outliers "
               f"{api.outlier_text(worst.outliers, worst.outlier_ratio)} (seed {seed}); ATE "
               f"against the {first.reference}")
    cols = [("method", "{}"), ("adapter", "{}"), ("status", "{}"), ("solver_time_s", "{:.3f}"),
            ("ate_trans_m", "{:.4f}"), ("dpose_m", "{:.2e}"), ("drot_deg", "{:.2e}"),
            ("dpose_m_log", "{:.2e}"), ("ate_between_m", "{:.1e}"), ("cost_rel", "{:.1e}"),
            ("inliers_differ", "{}")]

    def value(r, c):
        v = getattr(r.record, c) if hasattr(r.record, c) else getattr(r, c)
        if c == "adapter" and r.baseline is None and r.record.adapter == "numpy":
            v = f"numpy ({r.residual})"
        return v

    cells = [[c for c, _ in cols]] + [
        ["-" if value(r, c) is None else fmt.format(value(r, c)) for c, fmt in cols]
        for r in rows]
    widths = [max(len(row[i]) for row in cells) for i in range(len(cols))]
    for row in cells:
        click.echo("  ".join(v.ljust(w) for v, w in zip(row, widths)).rstrip())
    for r in rows:
        if r.record.message and r.record.status in ("unsupported", "failed", "unavailable"):
            click.echo(f"{r.record.method} on {r.record.adapter}: {r.record.message}")
    for r in rows:
        if r.flag is not None:
            click.echo(f"disagrees: {r.disagreement()}")

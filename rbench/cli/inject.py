"""``rbench inject``: a corrupted graph file and its outlier labels."""
from __future__ import annotations

import click

from rbench import choices
from rbench.cli.options import PATH, RATIO_HELP, given, model_option, read_kw, read_options
from rbench.errors import ConfigError
from rbench.output import guard


@click.command(help="Write DATASET with injected false loop closures and their ground-truth "
                    "labels.  " + RATIO_HELP)
@click.argument("dataset")
@click.option("--outliers", "ratio", type=float, default=None, help=RATIO_HELP)
@click.option("--count", type=int, default=None, help="Absolute number of outliers instead "
              "of --outliers.")
@click.option("--seed", type=int, default=0, show_default=True, help="Random seed; the same "
              "dataset, options and seed give byte-identical output.")
@model_option("Endpoint model: random (uniform, |i-j|>=2), local (second endpoint within "
              "--window of the first), group (runs of --group-size consecutive outliers "
              "sharing one transform: perceptual aliasing), local-group.")
@click.option("--window", type=int, default=20, show_default=True,
              help="Local models: max index distance of the two endpoints (poses).")
@click.option("--group-size", type=int, default=5, show_default=True,
              help="Group models: outliers per run.")
@click.option("--measurement", type=click.Choice(choices.OUTLIER_MEASUREMENTS), default="uniform",
              show_default=True, help="uniform: random rotation, translation uniform within "
              "the trajectory's extent; gaussian: around identity with --sigma-trans and "
              "--sigma-rot-deg.")
@click.option("--sigma-trans", type=float, default=0.3, show_default=True,
              help="gaussian measurement: translation std (metres).")
@click.option("--sigma-rot-deg", type=float, default=10.0, show_default=True,
              help="gaussian measurement: rotation std (degrees).")
@click.option("--information", default="copy", show_default=True,
              help="copy (from the dataset's loop closures) or comma-separated values: the "
                   "diagonal (3 in 2D, 6 in 3D) or the upper triangle (6 / 21), tangent "
                   "order translation then rotation.")
@click.option("--reject-consistent", is_flag=True,
              help="Redraw candidates consistent with the reference (ground truth, else the "
                   "initial guess): chi2 test of r^T Omega r at --reject-prob.")
@click.option("--reject-prob", type=float, default=0.99, show_default=True,
              help="Probability of the chi2 test of --reject-consistent.")
@click.option("--reject-test", type=click.Choice(["chi2", "risam"]), default="chi2",
              show_default=True, help="--reject-consistent's test: every edge of a group "
              "with x^2 >= the chi2 quantile (chi2), or the group's first edge with the norm "
              "x >= the quantile (risam, as riSAM's g2o-2-irl).")
@click.option("--radius", type=float, default=None,
              help="Close outliers: the first edge's endpoints within this many metres at "
                   "the reference (riSAM: 10).")
@click.option("--group-sizes", type=click.Choice(["fixed", "mixed"]), default="fixed",
              show_default=True, help="Group models: every group --group-size long, or "
              "each 1 or --group-size (riSAM's mixed).")
@click.option("--consistent-with", type=click.Choice(["auto", "clean-optimum"]),
              default="auto", show_default=True,
              help="Poses --reject-consistent and --radius use: ground truth else the "
                   "initial guess (auto), or the clean least-squares optimum X* (riSAM).")
@click.option("-o", "--output", type=PATH, required=True,
              help="Corrupted graph (.g2o or .graph).  Labels: each outlier edge is preceded "
                   "by the comment '# rbench:outlier'; OUTPUT.json holds the full spec.")
@read_options
def inject(dataset, ratio, count, seed, model, window, group_size, measurement, sigma_trans,
           sigma_rot_deg, information, reject_consistent, reject_prob, reject_test, radius,
           group_sizes, consistent_with, output, **read):
    from rbench import api

    if information != "copy":
        try:
            information = tuple(float(v) for v in information.split(","))
        except ValueError:
            raise ConfigError(f"--information: {information!r} is not 'copy' or numbers") from None
    fields = dict(window=window, group_size=group_size, measurement=measurement,
                  sigma_trans=sigma_trans, sigma_rot_deg=sigma_rot_deg,
                  information=information, reject_consistent=reject_consistent,
                  reject_prob=reject_prob, reject_test=reject_test, radius=radius,
                  group_sizes=group_sizes, consistent_with=consistent_with)
    if model in api.OUTLIER_PRESETS:         # a named model: only what was typed meets it
        fields = {k: v for k, v in fields.items() if k in given(*fields)}
    spec = api.outlier_spec(model, ratio=ratio, count=count, seed=seed, **fields)
    with guard(output, "-o"):
        labels = api.inject_to_file(dataset, spec, output, read_kw(**read))
    n_out, L = labels["n_outliers"], labels["n_original_loops"]
    ratio = api.ratio_text(api.outlier_ratio(n_out, L + n_out))
    click.echo(f"wrote {output}: {L} loop closures + {n_out} outliers "
               f"(R {ratio} of the loop closures); "
               f"labels in {output.with_name(output.name + '.json')}")

"""``rbench thresholds``: what each library is given for one canonical kernel."""
from __future__ import annotations

import json
import math

import click

from rbench.errors import ConfigError


@click.command(help="What to pass to GTSAM, g2o and Ceres for the same canonical kernel "
                    "(rbench.robust.mapping), as exact code: Python for GTSAM and g2o (g2opy), the "
                    "JSON spec rbench's Ceres helper reads (and C++ for Ceres' own losses).  "
                    "Each row's origin: native (the library's class), rbench-written (code "
                    "rbench ships inside the library) or unsupported (with the reason).  "
                    "KERNEL: l2, huber, cauchy, geman-mcclure, tukey, welsch, fair, "
                    "pseudo-huber, dcs, tls, l2-deadzone, arctan, tolerant, barron.")
@click.argument("kernel")
@click.option("--k", "threshold", type=float, default=None,
              help="Threshold in the kernel's canonical units (sigma; DCS: Phi, squared).  "
                   "Default: the kernel's default.")
@click.option("--prob", type=float, default=None,
              help="Threshold as a chi2 inlier probability instead (needs --dof).")
@click.option("--dof", type=int, default=None,
              help="Edge dimension for --prob and the TLS default (3: SE(2), 6: SE(3)).")
@click.option("--beta", type=float, default=None,
              help="Tolerant's beta (squared units; required for tolerant).")
@click.option("--alpha", type=float, default=None,
              help="Barron's shape alpha (required for barron; -inf and inf allowed).")
@click.option("--origin", type=click.Choice(["all", "native", "rbench-written"]),
              default="all", show_default=True,
              help="Only the rows of this origin: native (the library's own class) or "
                   "rbench-written (rbench's code inside the library).")
@click.option("--json", "as_json", is_flag=True,
              help="Print strict JSON instead of text (no NaN/Infinity: an infinite alpha "
                   "is the string \"inf\" / \"-inf\").")
def thresholds(kernel, threshold, prob, dof, beta, alpha, origin, as_json):
    from rbench import api

    name, info = api.kernel_info(kernel)
    given = {"--k": threshold, "--prob": prob}
    if threshold is not None and prob is not None:
        raise ConfigError("give --k or --prob, not both")
    if not info.has_threshold and (threshold is not None or prob is not None):
        raise ConfigError(f"{name} takes no threshold: drop "
                          f"{' and '.join(f for f, v in given.items() if v is not None)}")
    if threshold is not None and not (math.isfinite(threshold) and threshold > 0):
        raise ConfigError(f"--k must be a finite positive number, got {threshold!r}")
    if prob is not None and not 0.0 < prob < 1.0:
        raise ConfigError(f"--prob must be in (0, 1), got {prob!r}")
    if dof is not None and dof < 1:
        raise ConfigError(f"--dof must be a positive integer (the edge dimension), got {dof}")
    if prob is not None and dof is None:
        raise ConfigError("--dof is required with --prob")
    if info.has_threshold and info.default is None and threshold is None and prob is None:
        if info.default_probability is None:
            raise ConfigError(f"{name} has no default threshold ({info.default_reason}): "
                              f"give --k, or --prob with --dof")
        if dof is None:
            raise ConfigError(f"{name}'s default threshold is the chi2 "
                              f"{info.default_probability} quantile of the edge dimension: "
                              f"give --dof (or --k, or --prob with --dof)")
    extra = {}
    for flag, param, v in (("--beta", "beta", beta), ("--alpha", "alpha", alpha)):
        owner = next(n for n, i in api.KERNELS.items() if param in i.extra_params)
        if v is None and param in info.extra_params:
            raise ConfigError(f"{name} needs {flag}")
        if v is not None and param not in info.extra_params:
            raise ConfigError(f"{flag} is {owner}'s parameter; {name} has none")
        if v is not None:
            extra[param] = v
    if beta is not None and not (math.isfinite(beta) and beta > 0):
        raise ConfigError(f"--beta must be a finite positive number, got {beta!r}")
    if alpha is not None and math.isnan(alpha):
        raise ConfigError("--alpha must be a number, got nan")
    rep = api.thresholds(name, threshold, prob, dof, origin, **extra)
    if as_json:
        click.echo(json.dumps(rep, indent=1, allow_nan=False))
        return
    unit = {"sigma": "sigma units", "squared": "squared units"}[rep["units"]]
    params = "".join(f", {n} = {v}" for n, v in rep["params"].items())
    thr = "no threshold" if rep["threshold"] is None else \
        f"{rep['symbol']} = {rep['threshold']!r} ({unit})"
    click.echo(f"{name}: {thr}{params}; {info.formula}")
    if origin != "all":
        click.echo(f"(only {origin} rows: --origin {origin})")
    for title, rows in (("", rep["libraries"]), ("GNC (graduated non-convexity)", rep["gnc"]),
                        ("adaptive-barron / gnc-barron (alpha per iteration; threshold = c)",
                         rep["adaptive"])):
        if title and rows:
            click.echo(f"\n{title}")
        for r in rows:
            click.echo(f"{r['library']:<6} {r['origin']:<15} {r.get('units', '')}".rstrip())
            body = [f"# {r['note']}"] if r["origin"] == "unsupported" else (
                ([r["imports"]] if r["imports"] else [])
                + (["# rbench_ceres SPEC.json:"] if r["library"] == "ceres" else [])
                + r["call"].splitlines()
                + (["# C++ (ceres/loss_function.h):", r["cpp"]] if r["cpp"] else [])
                + ([f"# {r['note']}"] if r["note"] else []))
            for line in body:
                click.echo(f"    {line}")
    if not rep["libraries"] and not rep["gnc"] and not rep["adaptive"]:
        click.echo(f"no {origin} rows for {name}")

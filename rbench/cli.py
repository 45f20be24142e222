"""The ``rbench`` command line.  Each command parses options, calls one library function
and renders its result; errors rbench raises on purpose print as one line and exit 1."""
from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import click

from rbench import __version__
from rbench.errors import ConfigError, RbenchError
from rbench.robust.methods import GNC_MU0, GNC_SCHEDULES
from rbench.output import (OutputError, atomic_output, atomic_write, check_folder, check_parents, check_target, guard)

PATH = click.Path(path_type=Path)
"""Paths are checked by :mod:`rbench.output` (one-line errors, exit 1), not by click."""
RATIO_HELP = ("R = fraction of loop closures in the corrupted graph that are outliers: "
              "n_out = round(R*L/(1-R)) with L the original loop closures, 0 <= R < 1.")


def _read_options(f):
    """Reader options shared by every command that loads a dataset."""
    f = click.option("--toro-dialect", type=click.Choice(["toro", "isam"]), default=None,
                     help="Meaning of EDGE2/ODOMETRY/EDGE3 information.  toro: information, "
                          "2D order I11 I12 I22 I33 I13 I23.  isam: upper-triangular square-"
                          "root information, order I11 I12 I13 I22 I23 I33.  Default: detected "
                          "(2D: the only order making every edge positive definite; 3D: toro "
                          "if the file has VERTEX3 lines, else isam).")(f)
    f = click.option("--skip-unknown", is_flag=True, default=None,
                     help="Skip lines with tags rbench does not read (landmarks, BR, ...) "
                          "instead of failing.  Default: fail.")(f)
    f = click.option("--indefinite", type=click.Choice(["error", "block-diagonal"]),
                     default=None, help="Non-positive-definite information: error (default) "
                     "or block-diagonal (drop translation-rotation cross terms).")(f)
    f = click.option("--equiv", type=click.Choice(["ignore", "error"]), default=None,
                     help="TORO EQUIV lines: ignore (default, recorded) or error.")(f)
    return f


def _read_kw(toro_dialect, skip_unknown, indefinite, equiv) -> dict:
    return {"toro_dialect": toro_dialect, "skip_unknown": skip_unknown,
            "indefinite": indefinite, "equiv": equiv}


def _timeout_option(help_text: str):
    """``--timeout`` in seconds: refused (one line, exit 1) unless finite and > 0."""
    def check(ctx, param, value):
        if value is not None and not (math.isfinite(value) and value > 0):
            raise ConfigError(f"--timeout must be positive and finite (seconds), got {value:g}")
        return value
    return click.option("--timeout", "timeout_s", type=float, default=None, callback=check,
                        help=help_text)


class _Group(click.Group):
    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except RbenchError as exc:
            click.echo(f"rbench: error: {exc}", err=True)
            sys.exit(1)


INIT_HELP = ("Initial guess, the same for every adapter: file (the dataset's vertices), "
             "odometry, spanning-tree[?edges=odometry], chordal, robust-chordal, lago (2D), "
             "ground-truth, ground-truth+noise?rot_deg=D&trans_m=M&seed=S; add "
             "?outliers=exclude to keep the labelled outliers out of it (README 'Initial "
             "guess').")

@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="rbench")
def main():
    """rbench: like-for-like benchmarks of robust pose-graph back-ends.

    Datasets are named registry variants (see `rbench datasets list`), `synthetic:`
    generator specs, or file paths (g2o, TORO, iSAM).  Units: metres and radians in files;
    thresholds in whitened sigma units.  Public datasets are looked for in the directories
    of RBENCH_DATA_PATH, the gtsam wheel and the download cache (RBENCH_CACHE).
    """


# ------------------------------------------------------------------------------ datasets
@main.group()
def datasets():
    """List, inspect and fetch registered datasets."""


@datasets.command("list")
@click.option("--json", "as_json", is_flag=True, help="Print JSON instead of a table.")
def datasets_list(as_json):
    """Table of registered dataset variants: name, dimension, poses, edges, loop closures
    (edges whose ids differ by more than one), ground truth, and where the file is
    available here (data-path, gtsam, cache, generated, fetchable, missing)."""
    from rbench.graph import registry

    rows = []
    for e in registry.load_registry().values():
        gt = "yes" if (e.ground_truth or e.synthetic) else "no"
        rows.append({"name": e.name, "dim": e.dim, "poses": e.poses, "edges": e.edges,
                     "loops": e.loops, "ground_truth": gt,
                     "available": registry.availability(e)})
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
@_read_options
def datasets_info(dataset, as_json, init, ratio, seed, **read):
    """Load DATASET (a registry name, synthetic:GEN?k=v&..., or a file path) and print
    its counts, format, reader decisions, provenance and difficulty from --init: the
    initial ATE and the fractions of true loop closures (and injected outliers) outside
    the chi2(0.99) gate there."""
    from rbench import api
    from rbench.graph import registry
    from rbench.graph.outliers import OutlierSpec

    g = registry.load_dataset(dataset, **_read_kw(**read))
    info = g.summary()
    info["meta"] = g.meta
    outl = None if ratio is None else OutlierSpec(ratio=ratio, seed=seed)
    info["difficulty"] = api.difficulty(dataset, init, outl, read=_read_kw(**read))
    try:
        e = registry.get_entry(dataset)
        info.update(origin=e.origin, notes=e.notes)
    except RbenchError:
        pass
    if as_json:
        click.echo(json.dumps(info, indent=2, default=str))
        return
    for k in ("name", "dim", "poses", "edges", "odometry", "loop_closures", "outliers",
              "ground_truth"):
        click.echo(f"{k:14s} {info[k]}")
    m = g.meta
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
    click.echo(f"{'over gate':14s} {_percent(d['init_true_loops_over_gate'])} of true loop "
               f"closures, {_percent(d['init_outliers_over_gate'])} of outliers "
               f"(r^T Omega r > chi2({d['gate_prob']}, dof))")


@datasets.command("fetch")
@click.argument("dataset")
@click.option("--force", is_flag=True, help="Download again even if cached.")
def datasets_fetch(dataset, force):
    """Download DATASET (and its ground truth) into the cache, verifying sha256."""
    from rbench.graph import registry

    for p in registry.fetch_entry(registry.get_entry(dataset), force=force):
        click.echo(str(p))


# ------------------------------------------------------------------------------ convert
@main.command()
@click.argument("source")
@click.argument("target", type=PATH)
@click.option("--format", "fmt", type=click.Choice(["g2o", "toro"]), default=None,
              help="Output format.  Default: from TARGET's extension (.g2o, .graph).")
@_read_options
def convert(source, target, fmt, **read):
    """Convert SOURCE (file or dataset name) to TARGET (g2o or TORO).  Information is
    converted through rbench's tangent convention, so g2o's quaternion-part rotation
    information and TORO's entry order come out right."""
    from rbench.graph import io, registry

    fmt = io.format_for_path(check_target(target, "TARGET"), fmt)
    g = registry.load_dataset(source, **_read_kw(**read))
    with atomic_output(target, "TARGET") as tmp:
        io.write(g, tmp, fmt)
    click.echo(f"wrote {target}: {g.n_poses} poses, {g.n_edges} edges")


# ------------------------------------------------------------------------------ inject
@main.command(help="Write DATASET with injected false loop closures and their ground-truth "
                   "labels.  " + RATIO_HELP)
@click.argument("dataset")
@click.option("--outliers", "ratio", type=float, default=None, help=RATIO_HELP)
@click.option("--count", type=int, default=None, help="Absolute number of outliers instead "
              "of --outliers.")
@click.option("--seed", type=int, default=0, show_default=True, help="Random seed; the same "
              "dataset, options and seed give byte-identical output.")
@click.option("--model", type=click.Choice(["random", "local", "group", "local-group"]),
              default="random", show_default=True,
              help="Endpoint model: random (uniform, |i-j|>=2), local (second endpoint "
                   "within --window of the first), group (runs of --group-size consecutive "
                   "outliers sharing one transform: perceptual aliasing), local-group.")
@click.option("--window", type=int, default=20, show_default=True,
              help="Local models: max index distance of the two endpoints (poses).")
@click.option("--group-size", type=int, default=5, show_default=True,
              help="Group models: outliers per run.")
@click.option("--measurement", type=click.Choice(["uniform", "gaussian"]), default="uniform",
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
@click.option("-o", "--output", type=PATH, required=True,
              help="Corrupted graph (.g2o or .graph).  Labels: each outlier edge is preceded "
                   "by the comment '# rbench:outlier'; OUTPUT.json holds the full spec.")
@_read_options
def inject(dataset, ratio, count, seed, model, window, group_size, measurement, sigma_trans,
           sigma_rot_deg, information, reject_consistent, reject_prob, output, **read):
    from rbench import api
    from rbench.errors import ConfigError
    from rbench.graph.outliers import OutlierSpec

    if information != "copy":
        try:
            information = tuple(float(v) for v in information.split(","))
        except ValueError:
            raise ConfigError(f"--information: {information!r} is not 'copy' or numbers") from None
    spec = OutlierSpec(ratio=ratio, count=count, seed=seed, model=model, window=window,
                       group_size=group_size, measurement=measurement,
                       sigma_trans=sigma_trans, sigma_rot_deg=sigma_rot_deg,
                       information=information, reject_consistent=reject_consistent,
                       reject_prob=reject_prob)
    with guard(output, "-o"):
        labels = api.inject_to_file(dataset, spec, output, _read_kw(**read))
    n_out, L = labels["n_outliers"], labels["n_original_loops"]
    click.echo(f"wrote {output}: {L} loop closures + {n_out} outliers "
               f"({n_out / max(1, L + n_out):.3f} of loop closures); "
               f"labels in {output.with_name(output.name + '.json')}")


# ------------------------------------------------------------------------------ run
EXIT_BACKEND = 3
"""Exit status of ``rbench run`` when the back-end failed, diverged or timed out, and of
``rbench sweep`` when runs failed and none succeeded."""

REFERENCE_HELP = ("What ATE is measured against: auto (the clean graph's ground truth, else "
                  "its L2 optimum, else none), ground-truth, clean-l2-optimum, "
                  "l2-optimum-of-input (the L2 optimum of the graph as given, outliers "
                  "included: only for inputs known to be clean), none, or a FILE of poses "
                  "(TUM with vertex-id timestamps, g2o/TORO vertices, or a pose table).")
LABELS_HELP = ("Outlier labels for a file DATASET: rbench's sidecar JSON, a JSON list of "
               "edge indices or [id_i, id_j] pairs, or text with one 'edge', 'id_i id_j' or "
               "'n id_i id_j' per line (Vertigo's .outliers.txt).  Default: the file's "
               "'# rbench:outlier' markers or its FILE.json sidecar; none -> precision and "
               "recall are null.")


@main.command(help="Solve one (optionally corrupted) dataset with one method and adapter "
                   "and print ATE, RPE, outlier precision/recall, iterations, time, status.  "
                   "Default: the embedded synthetic Manhattan world manhattan2d-1k (1000 "
                   "poses, exact ground truth).  " + RATIO_HELP + "  Exit status: 0 when the "
                   "solve converged or stopped at its iteration cap (status converged / "
                   "max-iterations), 1 on a user error (nothing is solved), 2 on a usage "
                   "error, 3 when the back-end failed, diverged or timed out (the record "
                   "says which).")
@click.option("--dataset", default="manhattan2d-1k", show_default=True,
              help="Registry name, synthetic:GEN?k=v&..., or a file path.")
@click.option("--method", "method_name", default="gnc-tls", show_default=True,
              help="l2, huber, cauchy, geman-mcclure, tukey, welsch, fair, pseudo-huber, "
                   "dcs, tls, l2-deadzone, arctan, tolerant, barron (IRLS in GN/LM), "
                   "gnc-tls / gnc-gm (graduated non-convexity), sc / sc-sigmoid (switchable "
                   "constraints), max-mixture, adaptive-barron (alpha from the residuals, "
                   "Chebrolu et al. 2021) or gnc-barron (alpha annealed from 2); any of them "
                   "as pcm+<method>: PCM drops "
                   "inconsistent loop closures first.")
@click.option("--threshold", type=float, default=None,
              help="Kernel parameter in sigma units (DCS: Phi, squared units).  Default: the "
                   "kernel's (95 %-efficiency constants; TLS/GNC: chi2 0.99; tolerant has "
                   "none: required).")
@click.option("--prob", type=float, default=None,
              help="Threshold as a chi2 probability for the edge dimension instead.")
@click.option("--alpha", type=float, default=None,
              help="Barron's shape parameter alpha (required for barron; gnc-barron: the "
                   "target alpha, default -10).")
@click.option("--alpha-min", type=float, default=None,
              help="adaptive-barron: lower end of the alpha search, default -10 (up to 2).")
@click.option("--tau", type=float, default=None,
              help="adaptive-barron: truncation of the residual density, in units of c "
                   "(default 10).")
@click.option("--steps", type=int, default=None,
              help="gnc-barron: alpha steps from 2 to the target (default 6).")
@click.option("--beta", type=float, default=None,
              help="Tolerant's beta, squared sigma units (required for tolerant).")
@click.option("--xi", type=float, default=None,
              help="sc / sc-sigmoid: the switch prior's variance Xi (paper units; --threshold "
                   "k in sigma units is Xi = 1/k^2).  Default: the file's, else 1 (sigmoid 400).")
@click.option("--w", "w_null", type=float, default=None,
              help="max-mixture: the null hypothesis's information scale w in (0, 0.5).  "
                   "Default: the file's, else 1e-11.")
@click.option("--robustify", type=click.Choice(["loops", "all"]), default="loops",
              show_default=True, help="Edges the kernel applies to (odometry trusted).")
@click.option("--gnc-schedule", type=click.Choice(GNC_SCHEDULES),
              default="restart", show_default=True,
              help="GNC inner-solve schedule (README: GNC).")
@click.option("--gnc-inner-iterations", type=int, default=3, show_default=True,
              help="LM iterations per GNC outer iteration (restart and warm schedules).")
@click.option("--gnc-inner-tol", type=float, default=1e-3, show_default=True,
              help="fast schedule: inner steps stop once one lowers the weighted cost by "
                   "less than this fraction, in (0, 1).")
@click.option("--gnc-mu0", type=click.Choice(GNC_MU0), default="all", show_default=True,
              help="GNC's first control parameter from every robustified edge at the "
                   "initial guess (all), or from those inside the threshold (gate: trusts "
                   "a good guess such as --init robust-chordal; README: GNC).")
@click.option("--pcm-odom-prob", type=float, default=None,
              help="pcm+ methods: chi2 probability of PCM's odometry check (default "
                   "0.999999: 5.5 sigma in 2D, 6.2 in 3D).")
@click.option("--pcm-prob", type=float, default=None,
              help="pcm+ methods: chi2 probability of PCM's pairwise test (default 0.999999).")
@click.option("--pcm-clique", type=click.Choice(["auto", "exact", "heuristic"]), default=None,
              help="pcm+ methods: maximum-clique solver (default auto).")
@click.option("--adapter", default="numpy", show_default=True, help="Back-end (rbench methods).")
@click.option("--algorithm", type=click.Choice(["lm", "gn"]), default="lm", show_default=True)
@click.option("--max-iterations", type=int, default=100, show_default=True)
@_timeout_option("Solver time limit in seconds, > 0 (default: none).")
@click.option("--init", "--initial", "initial", default="file", show_default=True,
              help=INIT_HELP)
@click.option("--outliers", "ratio", type=float, default=None, help="Outlier ratio R.")
@click.option("--count", type=int, default=None, help="Absolute number of outliers.")
@click.option("--seed", type=int, default=0, show_default=True, help="Outlier seed.")
@click.option("--model", type=click.Choice(["random", "local", "group", "local-group"]),
              default="random", show_default=True, help="Outlier endpoint model.")
@click.option("--labels", "labels", default=None, help=LABELS_HELP)
@click.option("--reference", "reference", default="auto", show_default=True,
              help=REFERENCE_HELP)
@click.option("--allow-disconnected", is_flag=True,
              help="Solve a graph whose poses are not all connected to the gauge (an error "
                   "otherwise).")
@click.option("--json", "as_json", is_flag=True, help="Print the machine-readable record.")
@click.option("-o", "--output", "output_dir", type=PATH,
              default=None, help="Directory for record.json, trajectory.g2o, trajectory.tum, "
              "reference.tum (TUM: timestamp = vertex id, for evo) and weights.csv.")
def run(dataset, method_name, threshold, prob, alpha, alpha_min, tau, steps, beta, xi, w_null,
        robustify, gnc_schedule, gnc_inner_iterations, gnc_inner_tol, gnc_mu0,
        pcm_odom_prob, pcm_prob, pcm_clique, adapter, algorithm,
        max_iterations, timeout_s, initial, ratio, count, seed, model, labels, reference,
        allow_disconnected, as_json, output_dir):
    from rbench import api
    from rbench.solve.interface import SolveOptions
    from rbench.robust.methods import MethodSpec
    from rbench.graph.outliers import OutlierSpec

    if output_dir is not None:
        check_folder(output_dir, "-o")
    params = tuple((k, v) for k, v in (("alpha", alpha), ("beta", beta), ("xi", xi),
                                       ("w", w_null), ("alpha_min", alpha_min), ("tau", tau),
                                       ("steps", steps)) if v is not None)
    pcm = {k: v for k, v in (("pcm_odom_prob", pcm_odom_prob), ("pcm_prob", pcm_prob),
                             ("pcm_clique", pcm_clique)) if v is not None}
    method = MethodSpec.parse(method_name, threshold=threshold, probability=prob,
                              robustify=robustify, gnc_schedule=gnc_schedule,
                              gnc_inner_iterations=gnc_inner_iterations,
                              gnc_inner_tol=gnc_inner_tol, gnc_mu0=gnc_mu0, params=params,
                              **pcm)
    outl = None
    if ratio is not None or count is not None:
        outl = OutlierSpec(ratio=ratio, count=count, seed=seed, model=model)
    spec = api.RunSpec(dataset=dataset, outliers=outl, method=method, adapter=adapter,
                       options=SolveOptions(algorithm=algorithm, max_iterations=max_iterations,
                                            timeout_s=timeout_s, initial=initial),
                       labels=labels, reference=reference,
                       allow_disconnected=allow_disconnected)
    outcome = api.run(spec)
    rec = outcome.record
    for w in rec.warnings:
        click.echo(f"rbench: warning: {w}", err=True)
    if output_dir is not None:
        with guard(output_dir, "-o"):
            written = api.write_outputs(outcome, output_dir)
        if not as_json:
            click.echo(f"wrote {', '.join(sorted(Path(p).name for p in written.values()))} "
                       f"to {output_dir}")
    if as_json:
        click.echo(json.dumps(rec.to_dict(), indent=1))
    else:
        _print_record(rec)
    if not rec.ok:
        sys.exit(EXIT_BACKEND)


def _percent(v) -> str:
    return "-" if v is None else f"{100 * v:.1f} %"


def _print_record(rec) -> None:
    def f(v, fmt="{:.4g}"):
        return "-" if v is None else fmt.format(v)

    outl = "unlabelled" if rec.outliers is None else f"{rec.outliers} outliers"
    click.echo(f"{rec.graph_name}: {rec.poses} poses, {rec.edges} edges, {outl} | "
               f"{rec.method} on {rec.adapter}")
    click.echo(f"status {rec.status}  iterations {f(rec.iterations, '{}')}  "
               f"time {f(rec.solver_time_s, '{:.3f}')} s (total {f(rec.total_time_s, '{:.3f}')}"
               f" s)  cost {f(rec.cost)}")
    click.echo(f"start {rec.initial_guess} ({f(rec.init_time_s, '{:.3f}')} s): ATE "
               f"{f(rec.initial_ate_trans_m)} m; outside the chi2(0.99) gate: "
               f"{_percent(rec.init_true_loops_over_gate)} of true loop closures, "
               f"{_percent(rec.init_outliers_over_gate)} of outliers")
    if rec.prefilter_time_s is not None:
        click.echo(f"pre-filter: {rec.prefilter_rejected} loop closures rejected in "
                   f"{rec.prefilter_time_s:.3f} s")
    ref = rec.reference + (f" {rec.reference_source}" if rec.reference_source else "")
    if rec.reference_ok is False:
        ref += ", NOT SOUND"
    click.echo(f"ATE {f(rec.ate_trans_m)} m / {f(rec.ate_rot_deg)} deg  RPE {f(rec.rpe_trans_m)}"
               f" m / {f(rec.rpe_rot_deg)} deg  (reference: {ref})")
    if rec.outliers is None:
        click.echo("outliers: precision -  recall -  F1 -  (no labels)")
    elif rec.tp is not None:
        click.echo(f"outliers: precision {f(rec.precision, '{:.3f}')}  recall "
                   f"{f(rec.recall, '{:.3f}')}  F1 {f(rec.f1, '{:.3f}')}  (tp {rec.tp}, "
                   f"fp {rec.fp}, fn {rec.fn}; labels: {rec.labels})")
    if rec.status not in ("converged",) and rec.message:
        click.echo(f"message: {rec.message}")


@main.command(help="What to pass to GTSAM, g2o and Ceres for the same canonical kernel "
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
    import math

    from rbench.errors import ConfigError
    from rbench.robust.kernels import KERNELS, make_kernel, resolve_name
    from rbench.robust.mapping import report

    name = resolve_name(kernel)
    info = KERNELS[name]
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
        owner = next(n for n, i in KERNELS.items() if param in i.extra_params)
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
    rep = report(make_kernel(name, threshold, probability=prob, dof=dof, **extra), origin)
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


@main.command(help="Which method runs on which adapter (installed back-ends, plugins "
                   "included), and why not where it does not.")
@click.option("--json", "as_json", is_flag=True, help="Print JSON instead of a table.")
def methods(as_json):
    from rbench import api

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


@main.command(help="Run the same methods on the same corrupted instance through every "
                   "back-end and print how far each library lands from the NumPy engine run "
                   "in that library's residual convention (dpose_m, drot_deg: largest pose "
                   "difference; ate_between_m: aligned RMSE between the two; cost_rel; "
                   "inliers_differ: loop closures classified differently at weight 0.5) and "
                   "in rbench's own (dpose_m_log).  l2 runs on the clean graph.  " + RATIO_HELP)
@click.option("--dataset", default="manhattan2d-1k", show_default=True)
@click.option("--outliers", "ratio", type=float, default=0.1, show_default=True,
              help="Outlier ratio R.")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--model", type=click.Choice(["random", "local", "group", "local-group"]),
              default="random", show_default=True)
@click.option("--methods", "method_names", default="l2,huber,cauchy,gnc-tls",
              show_default=True, help="Comma-separated method names.")
@click.option("--adapters", "adapter_names", default=None,
              help="Comma-separated adapters (default: every available one).")
@click.option("--gnc-schedule", type=click.Choice(GNC_SCHEDULES),
              default="gtsam", show_default=True,
              help="GNC schedule for the back-ends that run rbench's outer loop (GTSAM has "
                   "only its own, 'gtsam').")
@click.option("--json", "as_json", is_flag=True, help="Print the rows as JSON.")
def crosscheck(dataset, ratio, seed, model, method_names, adapter_names, gnc_schedule,
               as_json):
    from rbench import api
    from rbench.graph.outliers import OutlierSpec

    rows = api.crosscheck(dataset, OutlierSpec(ratio=ratio, seed=seed, model=model),
                          [m.strip() for m in method_names.split(",")],
                          None if adapter_names is None else
                          [a.strip() for a in adapter_names.split(",")],
                          gnc_schedule=gnc_schedule)
    first = rows[0].record
    if as_json:
        click.echo(json.dumps([r.to_dict() for r in rows], indent=1))
        return
    n_out = max((r.record.outliers or 0) for r in rows)
    click.echo(f"{first.graph_name}: {first.poses} poses, {n_out} outliers (seed {seed}); ATE "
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


# ------------------------------------------------------------------------------ sweep
@main.command(help="Run a sweep: every combination of a TOML definition's datasets, "
                   "outliers, seeds, methods and adapters (README: Sweeps), each run in its "
                   "own process, results in the store.  CONFIG: a file or a shipped config "
                   "name (quick, paper, crosslib, aliasing, sphere-exercise).  Runs already "
                   "in the store are skipped, so an interrupted sweep resumes.  Exit status: "
                   "0 when a run of the sweep succeeded (converged or max-iterations, now or "
                   "stored before) or none failed, 1 on a user error (nothing runs) or when "
                   "the store cannot be written (the sweep stops; what it stored is whole), "
                   "2 on a usage error, 3 when runs failed and none succeeded (the failures "
                   "are counted by status, the first messages printed).")
@click.argument("config")
@click.option("--jobs", type=int, default=1, show_default=True,
              help="Runs in parallel (local processes).")
@_timeout_option("Hard wall-time limit per run, seconds > 0: the run's process is killed "
                 "(default: 2 x the solver timeout + 30 s, none without one).")
@click.option("--dry-run", is_flag=True, help="Print the expanded runs and an estimate; "
              "run nothing.")
@click.option("--rerun", type=click.Choice(["failed", "all"]), default=None,
              help="Redo stored runs: failed (not converged / max-iterations) or all.")
@click.option("--store", "store_path", type=PATH,
              default=None, help="Result store (default results/rbench.sqlite).")
@click.option("--scheduler", default=None,
              help="Address of a Dask scheduler (tcp://host:8786): run on that cluster.")
@click.option("--unsupported", "on_unsupported",
              type=click.Choice(["error", "record", "skip"]), default=None,
              help="Method x adapter pairs an adapter does not support: an error before "
                   "anything runs (default), recorded as 'unsupported' rows, or skipped.")
@click.option("--timing", is_flag=True, help="One run at a time, the machine's load "
              "average recorded with each run.")
@click.option("--threads", type=int, default=None,
              help="BLAS / OpenMP threads per run (default 1, so that results and times do "
              "not depend on --jobs).")
def sweep(config, jobs, timeout_s, dry_run, rerun, store_path, scheduler, on_unsupported,
          timing, threads):
    from rbench import sweep as sweep_mod
    from rbench.errors import ConfigError

    spec = sweep_mod.load(config, on_unsupported)
    for flag, value in (("--jobs", jobs), ("--threads", threads)):
        if value is not None and value < 1:
            raise ConfigError(f"{flag} must be >= 1, got {value}")
    store = _create_store(store_path)
    if dry_run:
        click.echo(sweep_mod.runner.describe(spec, store))
        return
    n = len(spec.runs) + len(spec.unsupported)
    click.echo(f"sweep {spec.name}: {n} runs ({spec.path}); store {store.path}")
    summary = sweep_mod.run_sweep(spec, store, jobs=jobs, timeout_s=timeout_s, rerun=rerun,
                                  scheduler=scheduler, timing=timing,
                                  progress=_progress(n), threads=threads)
    others = f"; {summary.by_other} by a concurrent sweep" if summary.by_other else ""
    click.echo(f"sweep {spec.name}: {summary.done} done, {summary.failed} failed, "
               f"{summary.unsupported} unsupported, {summary.skipped} skipped (already "
               f"stored{others}) in {summary.wall_s:.1f} s; results in {store.path} "
               f"(rbench results list --sweep {spec.name})")
    from rbench.run.record import OK_STATUSES

    if summary.failed and not summary.done and not store.keys(sweep=spec.name,
                                                              status=list(OK_STATUSES)):
        click.echo(_failure_summary(spec.name, summary.failures), err=True)
        sys.exit(EXIT_BACKEND)


def _failure_summary(name: str, failures: list, shown: int = 3) -> str:
    """What a sweep none of whose runs succeeded prints: the failures counted by status
    and the first line of the first ``shown`` messages."""
    import collections

    counts = collections.Counter(status for status, _ in failures)
    lines = [f"rbench: sweep {name}: no run succeeded: "
             + ", ".join(f"{c} {status}" for status, c in counts.most_common())]
    for _, message in failures[:shown]:
        first = (message.strip().splitlines() or [""])[0]
        lines.append(f"  {first[:200]}")
    if len(failures) > shown:
        lines.append(f"  ... and {len(failures) - shown} more (rbench results list --sweep "
                     f"{name} --status failed)")
    return "\n".join(lines)


def _create_store(store_path):
    """The result store at ``--store`` (default results/rbench.sqlite), created if missing;
    a folder that cannot be made or a file SQLite cannot open is one line naming it."""
    import sqlite3

    from rbench.store import DEFAULT_PATH, Store

    path = check_parents(store_path or DEFAULT_PATH, "--store")
    with guard(path, "--store"):
        try:
            return Store(path)
        except sqlite3.Error as exc:
            raise OutputError(path, f"cannot open the result store: {exc}", "--store") from None


def _progress(total: int):
    """A tqdm bar on a terminal, periodic plain lines otherwise."""
    from rbench.sweep.progress import plain_progress

    if not sys.stderr.isatty():
        return plain_progress()
    from tqdm import tqdm

    bar = tqdm(total=total, unit="run", dynamic_ncols=True, file=sys.stderr)

    def report(s, current):
        finished = s.done + s.failed + s.skipped + s.unsupported
        bar.update(finished - bar.n)
        bar.set_postfix_str(f"{s.done} ok, {s.failed} failed, {s.remaining} left | "
                            f"{current[:40]}", refresh=True)
        if s.remaining == 0:
            bar.close()
    return report




# ------------------------------------------------------------------------------ check
@main.command(help="CI regression check: run a small fixed sweep (CONFIG's runs, each "
                   "repeated) and compare status, iterations, cost, ATE, precision/recall, "
                   "the rejected loop closures and the solver time (in yardsticks, per run "
                   "and per adapter) with a committed baseline, both ways: any move beyond "
                   "its tolerance fails, better or worse (README: CI regression check).  "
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
    from rbench import check as check_mod

    for flag, path in (("--markdown", markdown), ("--junit", junit),
                       ("--baseline", baseline if update else None)):
        if path is not None:
            check_target(path, flag)
    if store_path is not None:
        check_parents(store_path, "--store")

    def progress(repeat, repeats, runs):
        click.echo(f"check: repeat {repeat + 1} of {repeats}: {runs} runs", err=True)
        return _progress(runs)

    result = api.check(config, baseline, update, jobs, store_path, progress)
    click.echo(check_mod.render_text(result, colour=sys.stdout.isatty()))
    for flag, path, text in (("--markdown", markdown, check_mod.render_markdown),
                             ("--junit", junit, check_mod.render_junit)):
        if path is not None:
            atomic_write(path, text(result), flag)
            click.echo(f"wrote {path}")
    sys.exit(result.exit_status)


# ------------------------------------------------------------------------------ results
@main.group()
def results():
    """List, show and export the runs in the result store (SQLite, default
    results/rbench.sqlite).  Filters take one value each and can be repeated."""


def _store_options(f):
    """--store and the filters shared by `results list` and `results export`."""
    for name in ("status", "adapter", "method", "dataset", "sweep"):
        f = click.option(f"--{name}", multiple=True, help=f"Only runs with this {name} "
                         "(repeat for several).")(f)
    return _store_option(f)


def _store_option(f):
    return click.option("--store", "store_path", type=PATH,
                        default=None, help="The result store (default: results/rbench.sqlite)."
                        )(f)


def _open_store(store_path):
    """The store a reading command reads, opened read-only: never created or changed."""
    from rbench.store import DEFAULT_PATH, Store

    return Store(store_path or DEFAULT_PATH, readonly=True)


def _filters(sweep, dataset, method, adapter, status) -> dict:
    return {k: list(v) for k, v in (("sweep", sweep), ("dataset", dataset), ("method", method),
                                    ("adapter", adapter), ("status", status)) if v}


@results.command("list")
@_store_options
@click.option("--json", "as_json", is_flag=True,
              help="Print a JSON list of {key, sweeps, artifacts, stored_at_utc, record}.")
def results_list(store_path, sweep, dataset, method, adapter, status, as_json):
    """Table of stored runs: key prefix, dataset, outliers, method, adapter, status, ATE
    (translation RMSE, m) and the run's total time (s), in the order they were stored."""
    with _open_store(store_path) as store:
        entries = store.entries(**_filters(sweep, dataset, method, adapter, status))
    if as_json:
        click.echo(json.dumps([{"key": e.key, "sweeps": list(e.sweeps),
                                "artifacts": list(e.artifact_names),
                                "stored_at_utc": e.stored_at_utc, "record": e.record.to_dict()}
                               for e in entries], indent=1))
        return
    if not entries:
        click.echo("no runs")
        return
    head = ["key", "dataset", "outliers", "method", "adapter", "status", "ate_m", "time_s"]
    cells = [head] + [
        [e.key[:12], e.record.dataset, _cell(e.record.outliers), e.record.method,
         e.record.adapter, e.record.status, _cell(e.record.ate_trans_m, "{:.4f}"),
         _cell(e.record.total_time_s, "{:.2f}")] for e in entries]
    widths = [max(len(row[i]) for row in cells) for i in range(len(head))]
    for row in cells:
        click.echo("  ".join(v.ljust(w) for v, w in zip(row, widths)).rstrip())


def _cell(v, fmt="{}") -> str:
    return "-" if v is None else fmt.format(v)


@results.command("show")
@click.argument("key")
@_store_option
def results_show(key, store_path):
    """The full record of the run KEY (a key or a unique prefix of one) as JSON."""
    with _open_store(store_path) as store:
        rec = store.get(key)
    click.echo(json.dumps(rec.to_dict(), indent=1))


@results.command("export")
@click.option("-o", "--output", type=PATH, required=True,
              help="The file to write: a regular file (replaced atomically) or a new path.")
@click.option("--format", "fmt", type=click.Choice(["csv", "parquet"]), default=None,
              help="Default: from the extension (.csv; .parquet or .pq).")
@_store_options
def results_export(output, fmt, store_path, sweep, dataset, method, adapter, status):
    """Write the matching runs as CSV or Parquet (pandas; Parquet through pyarrow): one row
    per run, one column per record field plus key, artifact_names and stored_at_utc;
    dict and tuple fields (spec, versions, warnings, extra) as JSON text."""
    from rbench.errors import ConfigError

    check_target(output, "-o")
    fmt = fmt or {".csv": "csv", ".parquet": "parquet", ".pq": "parquet"}.get(
        output.suffix.lower())
    if fmt is None:
        raise ConfigError(f"cannot tell the format of {output} from its extension: "
                          "give --format csv or --format parquet")
    with _open_store(store_path) as store:
        df = store.dataframe(**_filters(sweep, dataset, method, adapter, status))
    with atomic_output(output, "-o") as tmp:
        if fmt == "csv":
            df.to_csv(tmp, index=False)
        else:
            df.to_parquet(tmp, index=False, engine="pyarrow")
    click.echo(f"exported {len(df)} runs to {output} ({fmt})")


# ------------------------------------------------------------------------------ report
@main.command()
@click.option("--sweep", default=None, help="The sweep to report (default: the latest one).")
@_store_option
@click.option("--filter", "filters", multiple=True, metavar="KEY=VALUE",
              help="Only runs with KEY (dataset, method, adapter, status, ratio, seed, model) "
              "= VALUE; repeat (same key: any of, different keys: all of).")
@click.option("--format", "fmt", type=click.Choice(["md", "csv", "html", "latex"]),
              default="html", show_default=True)
@click.option("-o", "--output", "output_dir", type=PATH,
              default=None, help="Output folder (default: <store dir>/report/<sweep>).")
@click.option("--compare", nargs=2, default=None, metavar="A B",
              help="Paired comparison of two methods (METHOD or METHOD@ADAPTER) on the same "
              "instances: win/loss counts and a sign test.")
@click.option("--trajectory", "trajectories", multiple=True, metavar="KEY",
              help="Draw this run's trajectory overlay (key or prefix; repeat). Default: per "
              "dataset the summary's winner and L2 at the highest ratio.")
@click.option("--success-factor", type=float, default=2.0, show_default=True,
              help="Success: ATE <= max(FACTOR x clean-L2 ATE, FLOOR).")
@click.option("--success-floor", type=float, default=0.05, show_default=True,
              help="The success bound's absolute floor (m).")
@click.option("--no-plots", is_flag=True, help="Tables only.")
def report(sweep, store_path, filters, fmt, output_dir, compare, trajectories, success_factor,
           success_floor, no_plots):
    """Tables, figures and one HTML page from the result store (README "Reports")."""
    from rbench import report as report_mod
    from rbench.report.tables import parse_filters

    if output_dir is not None:
        check_folder(output_dir, "-o")
    with _open_store(store_path) as store:
        rep = report_mod.build(store, sweep, parse_filters(filters),
                               report_mod.SuccessRule(success_factor, success_floor), compare)
        keys = [store.resolve(k) for k in trajectories]
        out = output_dir or report_mod.default_output(store.path, rep.sweep)
        with guard(out, "-o" if output_dir else ""):
            written = report_mod.write(rep, out, fmt, plots=not no_plots,
                                       trajectories=keys, store=store)
    if rep.sign_test is not None:
        click.echo(rep.sign_test.text(*compare))
    for p in written:
        click.echo(f"wrote {p}")

if __name__ == "__main__":  # pragma: no cover
    main()

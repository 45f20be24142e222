"""``rbench run``: one dataset, one method, one adapter; the record printed."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import click

from rbench import choices
from rbench.cli.options import (EXIT_BACKEND, INIT_HELP, PATH, RATIO_HELP, given,
                                gnc_schedule_option, model_option, percent, read_kw,
                                read_options, renamed, timeout_option)
from rbench.cli.progress import StageProgress
from rbench.output import all_or_nothing, check_folder, check_writable, guard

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


@click.command(help="Solve one (optionally corrupted) dataset with one method and adapter "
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
@click.option("--probability", "prob", type=float, default=None,
              help="Threshold as a chi2 probability for the edge dimension instead.")
@renamed("--prob", "--probability", "prob", type=float)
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
@gnc_schedule_option(None, "GNC schedule.  Default: the method's -- gtsam (GncOptimizer's, the "
                           "reference) for gnc-tls / gnc-gm; a variant name (gnc-tls-fast, ...) "
                           "names its own (docs/methods.md: GNC).")
@click.option("--gnc-inner-iterations", type=int, default=3, show_default=True,
              help="LM iterations per GNC outer iteration (restart and warm schedules).")
@click.option("--gnc-inner-tol", type=float, default=1e-3, show_default=True,
              help="fast schedule: inner steps stop once one lowers the weighted cost by "
                   "less than this fraction, in (0, 1).")
@click.option("--gnc-mu0", type=click.Choice(choices.GNC_MU0), default=None,
              help="GNC's first control parameter from every robustified edge at the "
                   "initial guess (all), or from those inside the threshold (gate: trusts "
                   "a good guess such as --init robust-chordal; docs/methods.md: GNC).  Default: all, "
                   "or the variant's (gnc-tls-fast-gate, ...).")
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
@timeout_option("Solver time limit in seconds, > 0 (default: none).")
@click.option("--init", "initial", default="file", show_default=True, help=INIT_HELP)
@renamed("--initial", "--init", "initial")
@click.option("--outliers", "ratio", type=float, default=None, help="Outlier ratio R.")
@click.option("--count", type=int, default=None, help="Absolute number of outliers.")
@click.option("--seed", type=int, default=0, show_default=True, help="Outlier seed.")
@model_option("Outlier endpoint model.")
@click.option("--labels", "labels", default=None, help=LABELS_HELP)
@click.option("--reference", "reference", default="auto", show_default=True,
              help=REFERENCE_HELP)
@click.option("--allow-disconnected", is_flag=True,
              help="Solve a graph whose poses are not all connected to the gauge (an error "
                   "otherwise).")
@click.option("--json", "as_json", is_flag=True, help="Print the machine-readable record.")
@click.option("-q", "--quiet", is_flag=True, help="No progress on stderr (a live line on a "
              "terminal; elsewhere a line once a step lasts 2 s, then every 10 s).")
@click.option("-o", "--output", "output_dir", type=PATH,
              default=None, help="Directory for record.json, trajectory.g2o, trajectory.tum, "
              "reference.tum (TUM: timestamp = vertex id, for evo) and weights.csv.")
@read_options
def run(dataset, method_name, threshold, prob, alpha, alpha_min, tau, steps, beta, xi, w_null,
        robustify, gnc_schedule, gnc_inner_iterations, gnc_inner_tol, gnc_mu0,
        pcm_odom_prob, pcm_prob, pcm_clique, adapter, algorithm,
        max_iterations, timeout_s, initial, ratio, count, seed, model, labels, reference,
        allow_disconnected, as_json, quiet, output_dir, **read):
    from rbench import api

    if output_dir is not None:
        check_writable(check_folder(output_dir, "-o"), "-o")   # before the solve
    params = tuple((k, v) for k, v in (("alpha", alpha), ("beta", beta), ("xi", xi),
                                       ("w", w_null), ("alpha_min", alpha_min), ("tau", tau),
                                       ("steps", steps)) if v is not None)
    pcm = {k: v for k, v in (("pcm_odom_prob", pcm_odom_prob), ("pcm_prob", pcm_prob),
                             ("pcm_clique", pcm_clique)) if v is not None}
    gnc = {k: v for k, v in (("gnc_schedule", gnc_schedule), ("gnc_mu0", gnc_mu0))
           if v is not None}                  # only what was given: a variant names its own
    init_given = bool(given("initial")) or initial != "file"
    preset = api.preset(method_name, initial if init_given else None)
    if preset is not None:                    # a method with its start: both from the preset
        method_name, initial = preset.method, preset.init
    method = api.MethodSpec.parse(method_name, threshold=threshold, probability=prob,
                                  robustify=robustify, gnc_inner_iterations=gnc_inner_iterations,
                                  gnc_inner_tol=gnc_inner_tol, params=params, **gnc, **pcm)
    outl = None
    if ratio is not None or count is not None:
        outl = api.outlier_spec(model, ratio=ratio, count=count, seed=seed)
    spec = api.RunSpec(dataset=dataset, outliers=outl, method=method, adapter=adapter,
                       options=api.SolveOptions(algorithm=algorithm,
                                                max_iterations=max_iterations,
                                                timeout_s=timeout_s, initial=initial),
                       labels=labels, reference=reference,
                       allow_disconnected=allow_disconnected,
                       preset=None if preset is None else preset.name)
    with StageProgress(enabled=not quiet) as progress:
        outcome = api.run(spec, read=read_kw(**read), progress=progress)
    rec = outcome.record
    for w in rec.warnings:
        click.echo(f"rbench: warning: {w}", err=True)
    if output_dir is not None:
        with guard(output_dir, "-o"), all_or_nothing(output_dir):
            written = api.write_outputs(outcome, output_dir)
        if not as_json:
            click.echo(f"wrote {', '.join(sorted(Path(p).name for p in written.values()))} "
                       f"to {output_dir}")
    if as_json:
        click.echo(json.dumps(rec.to_dict(), indent=1))
    else:
        print_record(rec)
    if not rec.ok:
        sys.exit(EXIT_BACKEND)


def print_record(rec) -> None:
    from rbench import api

    def f(v, fmt="{:.4g}"):
        return "-" if v is None else fmt.format(v)

    outl = api.outlier_text(rec.outliers, rec.outlier_ratio)
    head = [f"{rec.graph_name}: {rec.poses} poses, {rec.edges} edges, {rec.loop_closures} "
            f"loop closures, outliers {outl} | {rec.method} on {rec.adapter}",
            f"status {rec.status}  iterations {f(rec.iterations, '{}')}  "
            f"time {f(rec.solver_time_s, '{:.3f}')} s (total {f(rec.total_time_s, '{:.3f}')}"
            f" s)  cost {f(rec.cost)}"]
    for line in head if rec.ok else head[::-1]:  # a failed solve says so before anything
        click.echo(line)
    extra = rec.extra or {}
    used = extra.get("start", rec.initial_guess)
    click.echo(f"start {used} ({f(rec.init_time_s, '{:.3f}')} s): ATE "
               f"{f(rec.initial_ate_trans_m)} m; outside the chi2(0.99) gate: "
               f"{percent(rec.init_true_loops_over_gate)} of true loop closures, "
               f"{percent(rec.init_outliers_over_gate)} of outliers")
    hint = api.start_hint(rec)
    if hint:
        click.echo(hint)
    if "start" in extra:                         # a guarded preset: which branch ran
        chose = extra.get("guard_start", used)
        fallback = extra.get("answer_against", extra.get("fallback"))
        ran = f", running {fallback}" if chose == "file" and fallback else ""
        click.echo(f"guard (the method's objective at each start): "
                   f"{f(extra.get('guard_objective_init'), '{:.6g}')} at {rec.initial_guess}, "
                   f"{f(extra.get('guard_objective_file'), '{:.6g}')} at the file's guess -> "
                   f"{chose}{ran}")
    if "answer" in extra:                        # the answer guard (rbench.run.presets)
        click.echo("answer guard (odometry and priors' x^2 / loop closures kept / odometry "
                   "and priors outside the gate / the preset's objective): "
                   + answer_guard_text(extra))
    verdict = api.objective_verdict(rec)
    if verdict is not None:
        click.echo(f"objective {rec.objective_answer:.6g} at the answer, "
                   f"{rec.objective_reference:.6g} at the clean optimum X*: "
                   + api.OBJECTIVE_VERDICTS[verdict])
    if rec.prefilter_time_s is not None:
        click.echo(f"pre-filter: {rec.prefilter_rejected} loop closures rejected in "
                   f"{rec.prefilter_time_s:.3f} s")
    ref = rec.reference + (f" {rec.reference_source}" if rec.reference_source else "")
    if rec.reference_ok is False:
        ref += ", NOT SOUND"
    ate = "ATE" if rec.ok else f"ATE of the returned poses ({rec.status})"
    click.echo(f"{ate} {f(rec.ate_trans_m)} m / {f(rec.ate_rot_deg)} deg  RPE "
               f"{f(rec.rpe_trans_m)} m / {f(rec.rpe_rot_deg)} deg  (reference: {ref})")
    if rec.outliers is None:
        click.echo("outliers: precision -  recall -  F1 -  (no labels)")
    elif rec.tp is not None:
        click.echo(f"outliers: precision {f(rec.precision, '{:.3f}')}  recall "
                   f"{f(rec.recall, '{:.3f}')}  F1 {f(rec.f1, '{:.3f}')}  (tp {rec.tp}, "
                   f"fp {rec.fp}, fn {rec.fn}; labels: {rec.labels})")
    if rec.status not in ("converged",) and rec.message:
        click.echo(f"message: {rec.message}")


def answer_guard_text(extra: dict) -> str:
    """The answer guard's account (:mod:`rbench.run.guard`): each answer weighed, by the
    method that gave it, and the one kept."""
    f = lambda v: "-" if v is None else f"{v:.6g}"      # noqa: E731
    names = {"preset": "the preset", "fallback": extra.get("answer_against")
             or extra.get("fallback"), "second": extra.get("answer_second")}
    parts = []
    for role, name in names.items():
        if f"answer_strain_{role}" in extra:
            parts.append(f"{name} {f(extra[f'answer_strain_{role}'])} / "
                         f"{extra.get(f'answer_kept_{role}')} / "
                         f"{extra.get(f'answer_outside_{role}', '-')} / "
                         f"{f(extra.get(f'answer_objective_{role}'))}")
        elif f"answer_{role}_status" in extra:
            parts.append(f"{name}: {extra[f'answer_{role}_status']}")
    return ", ".join(parts) + f" -> {names.get(extra['answer'], extra['answer'])}"

"""``rbench sweep``: every run of a TOML definition into the result store."""
from __future__ import annotations

import collections
import sqlite3
import sys

import click

from rbench.cli.options import EXIT_BACKEND, PATH, progress, timeout_option
from rbench.errors import ConfigError
from rbench.output import OutputError, check_parents, guard


@click.command(help="Run a sweep: every combination of a TOML definition's datasets, "
                    "outliers, seeds, methods and adapters (docs/sweeps.md), each run in its "
                    "own process, results in the store.  CONFIG: a file or a shipped config "
                    "name (quick, paper, crosslib, aliasing, sphere-exercise, results).  Runs "
                    "already in the store are skipped, so an interrupted sweep resumes.  Exit "
                    "status: "
                    "0 when a run of the sweep succeeded (converged or max-iterations, now or "
                    "stored before) or none failed, 1 on a user error (nothing runs) or when "
                    "the store cannot be written (the sweep stops; what it stored is whole), "
                    "2 on a usage error, 3 when runs failed and none succeeded (the failures "
                    "are counted by status, the first messages printed).")
@click.argument("config")
@click.option("--jobs", type=int, default=1, show_default=True,
              help="Runs in parallel (local processes).")
@timeout_option("Hard wall-time limit per run, seconds > 0: the run's process is killed "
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
    from rbench import api

    spec = api.load_sweep(config, on_unsupported)
    for flag, value in (("--jobs", jobs), ("--threads", threads)):
        if value is not None and value < 1:
            raise ConfigError(f"{flag} must be >= 1, got {value}")
    store = create_store(store_path)
    if dry_run:
        click.echo(api.describe_sweep(spec, store))
        return
    n = len(spec.runs) + len(spec.unsupported)
    click.echo(f"sweep {spec.name}: {n} runs ({spec.path}); store {store.path}")
    summary = api.sweep(spec, store, jobs=jobs, timeout_s=timeout_s, rerun=rerun,
                        scheduler=scheduler, timing=timing, progress=progress(n),
                        threads=threads)
    others = f"; {summary.by_other} by a concurrent sweep" if summary.by_other else ""
    click.echo(f"sweep {spec.name}: {summary.done} done, {summary.failed} failed, "
               f"{summary.unsupported} unsupported, {summary.skipped} skipped (already "
               f"stored{others}) in {summary.wall_s:.1f} s; results in {store.path} "
               f"(rbench results list --sweep {spec.name})")
    if summary.failed and not summary.done and not store.keys(sweep=spec.name,
                                                              status=list(api.OK_STATUSES)):
        click.echo(failure_summary(spec.name, summary.failures), err=True)
        sys.exit(EXIT_BACKEND)


def failure_summary(name: str, failures: list, shown: int = 3) -> str:
    """What a sweep none of whose runs succeeded prints: the failures counted by status
    and the first line of the first ``shown`` messages."""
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


def create_store(store_path):
    """The result store at ``--store`` (default results/rbench.sqlite), created if missing;
    a folder that cannot be made or a file SQLite cannot open is one line naming it."""
    from rbench import api

    path = check_parents(store_path or api.default_store(), "--store")
    with guard(path, "--store"):
        try:
            return api.open_store(path)
        except sqlite3.Error as exc:
            raise OutputError(path, f"cannot open the result store: {exc}", "--store") from None

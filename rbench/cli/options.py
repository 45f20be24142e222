"""What several commands share: option decorators and help texts, written once, and the
small helpers behind them (the result store a command opens, the sweep progress bar)."""
from __future__ import annotations

import math
import sys
from pathlib import Path

import click

from rbench import choices
from rbench.errors import ConfigError

PATH = click.Path(path_type=Path)
"""Paths are checked by :mod:`rbench.output` (one-line errors, exit 1), not by click."""

EXIT_BACKEND = 3
"""Exit status of ``rbench run`` when the back-end failed, diverged or timed out, and of
``rbench sweep`` when runs failed and none succeeded."""

RATIO_HELP = ("R = fraction of loop closures in the corrupted graph that are outliers: "
              "n_out = round(R*L/(1-R)) with L the original loop closures, 0 <= R < 1.")

INIT_HELP = ("Initial guess, the same for every adapter: file (the dataset's vertices), "
             "odometry, spanning-tree[?edges=odometry], chordal, robust-chordal, lago (2D), "
             "ground-truth, ground-truth+noise?rot_deg=D&trans_m=M&seed=S; add "
             "?outliers=exclude to keep the labelled outliers out of it (docs/running.md "
             "'Initial guess').")


def read_options(f):
    """Reader options shared by every command that loads a dataset; :func:`read_kw` turns
    them into the ``read`` dict of :mod:`rbench.api`."""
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


def read_kw(toro_dialect, skip_unknown, indefinite, equiv) -> dict:
    return {"toro_dialect": toro_dialect, "skip_unknown": skip_unknown,
            "indefinite": indefinite, "equiv": equiv}


def timeout_option(help_text: str):
    """``--timeout`` in seconds: refused (one line, exit 1) unless finite and > 0."""
    def check(ctx, param, value):
        if value is not None and not (math.isfinite(value) and value > 0):
            raise ConfigError(f"--timeout must be positive and finite (seconds), got {value:g}")
        return value
    return click.option("--timeout", "timeout_s", type=float, default=None, callback=check,
                        help=help_text)


def model_option(help_text: str | None = None):
    """``--model``: the outlier endpoint model, or a named model from the literature
    (``risam-close``, ...: ``choices.OUTLIER_PRESETS``; default random)."""
    return click.option("--model", type=click.Choice([*choices.OUTLIER_MODELS,
                                                     *choices.OUTLIER_PRESETS]),
                        default="random", show_default=True,
                        help=(help_text or "Outlier model.") + "  Named models: "
                        + ", ".join(choices.OUTLIER_PRESETS) + " (docs/outliers.md).")


def given(*names: str) -> set[str]:
    """Which of the current command's parameters ``names`` were given on the command line
    (a preset fixes fields: only what the user typed may meet them)."""
    ctx = click.get_current_context()
    return {n for n in names
            if ctx.get_parameter_source(n) is click.core.ParameterSource.COMMANDLINE}


def gnc_schedule_option(default: str | None, help_text: str):
    """``--gnc-schedule``: GNC's inner-solve schedule (None: the method's own -- the
    reference ``gtsam`` for ``gnc-tls`` / ``gnc-gm``, a variant's for a variant name)."""
    return click.option("--gnc-schedule", type=click.Choice(choices.GNC_SCHEDULES),
                        default=default, show_default=default is not None, help=help_text)


def store_option(f):
    """``--store``: the result store a command reads (default results/rbench.sqlite)."""
    return click.option("--store", "store_path", type=PATH,
                        default=None, help="The result store (default: results/rbench.sqlite)."
                        )(f)


def open_store(store_path):
    """The store a reading command reads, opened read-only: never created or changed."""
    from rbench import api

    return api.open_store(store_path, readonly=True)


def progress(total: int):
    """A tqdm bar on a terminal, periodic plain lines otherwise."""
    if not sys.stderr.isatty():
        from rbench import api

        return api.plain_progress()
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


def percent(v) -> str:
    """A fraction as ``12.3 %``; ``-`` for None."""
    return "-" if v is None else f"{100 * v:.1f} %"


def renamed(old: str, new: str, param: str, **option_kw):
    """Accept ``old``, the deprecated spelling of the flag ``new`` (parameter ``param``),
    for one release: the value goes to ``param`` and a one-line warning says so
    (:func:`rbench.errors.deprecated`); giving both is a usage error.  The old flag is
    hidden from ``--help``."""
    import functools

    from rbench.errors import deprecated

    hidden = f"_renamed_{param}"

    def decorate(command):
        @functools.wraps(command)
        def wrapper(*args, **kw):
            value = kw.pop(hidden, None)
            if value is not None:
                ctx = click.get_current_context()
                if ctx.get_parameter_source(param) is click.core.ParameterSource.COMMANDLINE:
                    raise click.UsageError(f"give {new} or its old spelling {old}, not both")
                deprecated(old, new, ctx.command_path)
                kw[param] = value
            return command(*args, **kw)
        return click.option(old, hidden, hidden=True, default=None, **option_kw)(wrapper)
    return decorate

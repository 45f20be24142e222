"""A check config: a sweep config (:mod:`rbench.sweep.config`) plus a ``[check]`` table.

``[check]`` holds ``repeats`` (how often the sweep runs), ``jobs`` (runs at a time),
``yardstick_repeats`` (timings of the yardstick per measurement,
:mod:`rbench.check.yardstick`) and ``[check.tolerances]``: per compared field, how far it
may move before the check fails (docs/check.md states the shipped values
and the reproducibility they were measured against).
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

from rbench.errors import ConfigError
from rbench.sweep.config import require_known

CHECK_KEYS = {"repeats", "jobs", "yardstick_repeats", "tolerances"}
NUMBER_FIELDS = ("cost", "ate_trans_m", "ate_rot_deg", "precision", "recall")
"""Accuracy fields compared as numbers, ``abs + rel * |baseline|`` either way."""
TOLERANCE_KEYS = {**{f: {"abs", "rel"} for f in NUMBER_FIELDS},
                  "iterations": {"abs"}, "rejected": {"abs"},
                  "time_ratio": {"factor", "floor"}, "adapter_time": {"factor"}}


@dataclasses.dataclass(frozen=True)
class Tolerance:
    """How far a field may move and still count as unchanged: ``abs + rel * |baseline|``
    for numbers, ``abs`` iterations or loop closures for counts and the rejected set; for
    times a ``factor`` either way, with per-run ratios below ``floor`` yardsticks raised
    to it (a solve shorter than a few yardsticks is timer and scheduler noise)."""

    abs: float = 0.0
    rel: float = 0.0
    factor: float = 1.0
    floor: float = 0.0

    def allowed(self, baseline: float) -> float:
        return self.abs + self.rel * abs(baseline)

    def text(self, metric: str) -> str:
        if metric in ("time_ratio", "adapter_time"):
            return f"x{self.factor:g}" + (f", floor {self.floor:g}" if self.floor else "")
        if metric == "rejected":
            return f"{self.abs:g} edges"
        if metric == "iterations":
            return f"{self.abs:g}"
        parts = [f"abs {self.abs:g}"] + ([f"rel {self.rel:g}"] if self.rel else [])
        return " + ".join(parts)


DEFAULT_TOLERANCES = {
    "cost": Tolerance(abs=1e-9, rel=1e-6), "ate_trans_m": Tolerance(abs=1e-6, rel=1e-6),
    "ate_rot_deg": Tolerance(abs=1e-6, rel=1e-6), "precision": Tolerance(abs=1e-9),
    "recall": Tolerance(abs=1e-9), "iterations": Tolerance(abs=0),
    "rejected": Tolerance(abs=0), "time_ratio": Tolerance(factor=6.0, floor=5.0),
    "adapter_time": Tolerance(factor=2.0)}
"""Accuracy: above the largest spread measured between repeats, checks and CPUs, far
below any real change; times: above the largest move measured at the machine's real load
(docs/check.md "Tolerances and the measured reproducibility")."""


@dataclasses.dataclass(frozen=True)
class CheckConfig:
    """A loaded check config: the sweep to run, how often, how many runs at a time, how
    often the yardstick is timed per measurement, and the tolerance of each field."""

    sweep: Any                       # rbench.sweep.SweepSpec
    repeats: int = 3
    jobs: int = 1
    yardstick_repeats: int = 5
    tolerances: dict = dataclasses.field(default_factory=lambda: dict(DEFAULT_TOLERANCES))


def load_config(name_or_path: str) -> CheckConfig:
    """A check config: a sweep file (a path or a shipped name, ``ci``) whose ``[check]``
    table is taken out and validated here, the rest expanded by the sweep loader.  Every
    adapter must be available and every registry dataset present: otherwise a
    :class:`ConfigError` before anything runs."""
    from rbench.sweep import config as sweep_config

    path, data = sweep_config.read(name_or_path)
    table = data.pop("check", None)
    if not isinstance(table, dict):
        raise ConfigError(f"{path}: a check config needs a [check] table (docs/check.md)")
    cfg = _check_table(str(path), table, sweep_config.expand(data, str(path)))
    _require_available(str(path), cfg)
    _require_datasets(str(path), cfg)
    return cfg


def _check_table(path: str, table: dict, sweep) -> CheckConfig:
    if "time_reference" in table:
        raise ConfigError(f"{path}: check.time_reference is gone: times are divided by an "
                          "rbench-independent yardstick (docs/check.md); "
                          "remove the key")
    _known(path, "check", table, CHECK_KEYS)
    ints = {k: table.get(k, d) for k, d in (("repeats", 3), ("jobs", 1),
                                            ("yardstick_repeats", 5))}
    for key, v in ints.items():
        if not isinstance(v, int) or isinstance(v, bool) or v < 1:
            raise ConfigError(f"{path}: check.{key} = {v!r}: an integer >= 1")
    tols = dict(DEFAULT_TOLERANCES)
    given = table.get("tolerances", {})
    _known(path, "check.tolerances", given, set(TOLERANCE_KEYS))
    for metric, t in given.items():
        if metric == "time_ratio" and isinstance(t, dict) and "floor_s" in t:
            raise ConfigError(f"{path}: check.tolerances.time_ratio.floor_s is gone: give "
                              "`floor` in yardsticks (docs/check.md)")
        _known(path, f"check.tolerances.{metric}", t, TOLERANCE_KEYS[metric])
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and v >= 0
                   and math.isfinite(v) for v in t.values()):
            raise ConfigError(f"{path}: check.tolerances.{metric} = {t!r}: numbers >= 0")
        tols[metric] = dataclasses.replace(tols[metric], **{k: float(v) for k, v in t.items()})
    for metric in ("time_ratio", "adapter_time"):
        if tols[metric].factor < 1:
            raise ConfigError(f"{path}: check.tolerances.{metric}.factor = "
                              f"{tols[metric].factor:g}: a factor >= 1")
    return CheckConfig(sweep, ints["repeats"], ints["jobs"], ints["yardstick_repeats"], tols)


def _known(path: str, key: str, table, allowed: set) -> None:
    if not isinstance(table, dict):
        raise ConfigError(f"{path}: {key} = {table!r}: a table")
    require_known(path, key, table, allowed)


def _require_available(path: str, cfg: CheckConfig) -> None:
    from rbench.solve.interface import AdapterUnavailable, get_adapter

    for name in sorted({s.adapter for s in cfg.sweep.runs}):
        try:
            get_adapter(name)
        except AdapterUnavailable as exc:
            raise ConfigError(f"{path}: {exc}; a check runs every adapter it names (install "
                              "it, or remove it from the config and update the baseline)") \
                from None


def _require_datasets(path: str, cfg: CheckConfig) -> None:
    """Registry datasets must be here: a run that cannot load its data would otherwise
    be missing from the check, a failure instead of the user error it is."""
    from rbench.graph import registry

    for name in sorted({s.dataset for s in cfg.sweep.runs}):
        if name.startswith("synthetic:") or Path(name).is_file():
            continue
        where = registry.availability(registry.get_entry(name))
        if where not in ("data-path", "gtsam", "cache", "generated"):
            raise ConfigError(f"{path}: dataset {name} is {where} here: point "
                              f"{registry.DATA_PATH_ENV} at the public datasets or run "
                              f"`rbench datasets fetch {name}`")


def shown_path(path: str) -> str:
    """A shipped config as ``configs/NAME.toml`` (no machine's checkout path in a
    committed file), any other as given."""
    from rbench.sweep.config import CONFIG_DIR

    p = Path(path).resolve()
    return str(p.relative_to(CONFIG_DIR.parent)) if p.is_relative_to(CONFIG_DIR) else path

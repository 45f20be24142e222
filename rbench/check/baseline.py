"""The committed baseline: one JSON document (format ``rbench-check-baseline``, version 2)
with where and when it was made, the yardstick, and one entry per run keyed by its
readable id.  Written sorted and indented, so that ``rbench check --update`` leaves a
reviewable diff."""
from __future__ import annotations

import dataclasses
import datetime
import json
from pathlib import Path
from typing import Any

from rbench.errors import ConfigError
from rbench.check.config import CheckConfig, shown_path
from rbench.check.measure import Measured, Measurement

BASELINE_FORMAT = "rbench-check-baseline"
BASELINE_VERSION = 2


@dataclasses.dataclass(frozen=True)
class Baseline:
    """A baseline file: where and when it came from, and its runs."""

    runs: dict
    meta: dict


def environment_meta() -> dict[str, Any]:
    """Versions, rbench commit and machine of this process (:mod:`rbench.run.record`)."""
    from rbench.run.record import environment

    env = environment()
    return {k: env[k] for k in ("rbench_version", "rbench_commit", "versions", "host",
                                "cpu_model", "machine")}


def baseline_document(cfg: CheckConfig, measured: Measured) -> dict[str, Any]:
    """The JSON document ``--update`` writes."""
    now = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
    return {"format": BASELINE_FORMAT, "format_version": BASELINE_VERSION,
            "created_at_utc": now, "config": shown_path(cfg.sweep.path),
            "repeats": cfg.repeats, "yardstick": measured.yardstick.to_json(),
            **environment_meta(),
            "runs": {k: m.to_json() for k, m in measured.runs.items()}}


def write_baseline(path, doc: dict[str, Any]) -> None:
    """Indented, sorted keys, one trailing newline; written whole, then renamed
    (:func:`rbench.output.atomic_write`: only over a regular file)."""
    from rbench.output import atomic_write

    atomic_write(path, json.dumps(doc, indent=1, sort_keys=True, allow_nan=False) + "\n",
                 "--baseline")


def read_baseline(path, any_version: bool = False) -> Baseline:
    """A baseline file; a missing or malformed one is a :class:`ConfigError` saying how
    to make one.  ``any_version`` (``--update``): a baseline of another format version
    gives its metadata and no runs (the new one replaces it; nothing to diff)."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"no baseline at {path}: create it with `rbench check --update "
                          f"--baseline {path}` and commit it")
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: not a baseline (not JSON: {exc})") from None
    if not isinstance(doc, dict) or doc.get("format") != BASELINE_FORMAT:
        raise ConfigError(f"{path}: not an rbench check baseline (no \"format\": "
                          f"\"{BASELINE_FORMAT}\")")
    if doc.get("format_version") != BASELINE_VERSION:
        if any_version:
            return Baseline({}, {k: v for k, v in doc.items() if k != "runs"})
        raise ConfigError(f"{path}: baseline format version {doc.get('format_version')!r}; "
                          f"this rbench reads {BASELINE_VERSION} (re-make it with `rbench "
                          f"check --update --baseline {path}`)")
    try:
        runs = {k: Measurement.from_json(k, v) for k, v in doc["runs"].items()}
    except (KeyError, TypeError, ValueError) as exc:
        raise ConfigError(f"{path}: malformed baseline run ({exc})") from None
    return Baseline(runs, {k: v for k, v in doc.items() if k != "runs"})


def environment_changes(old: dict, new: dict) -> list[str]:
    """What differs between two baselines' environments (versions, machine, commit)."""
    lines = []
    ov, nv = old.get("versions", {}), new.get("versions", {})
    for k in sorted(set(ov) | set(nv)):
        if ov.get(k) != nv.get(k):
            lines.append(f"{k}: {ov.get(k, '-')} -> {nv.get(k, '-')}")
    for k in ("rbench_version", "rbench_commit", "host", "cpu_model"):
        if old.get(k) != new.get(k):
            lines.append(f"{k}: {old.get(k, '-')} -> {new.get(k, '-')}")
    return lines

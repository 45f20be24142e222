"""One ``rbench check``: load the config, read the baseline, measure, compare, and with
``--update`` write the new baseline."""
from __future__ import annotations

import dataclasses
import time
from pathlib import Path

from rbench.errors import ConfigError
from rbench.check import baseline as baseline_mod
from rbench.check.compare import Finding, compare
from rbench.check.config import CheckConfig, load_config
from rbench.check.measure import measure
from rbench.check.yardstick import Yardstick

EXIT_OK, EXIT_ERROR, EXIT_CHANGED = 0, 1, 4
"""Exit statuses of ``rbench check``: nothing moved beyond its tolerance; a user error
(bad config, missing baseline; printed as ``rbench: error: ...``); a change the baseline
does not know about (better or worse)."""


@dataclasses.dataclass(frozen=True)
class CheckResult:
    """A check's outcome: the runs measured, the yardstick, the findings against the
    baseline (empty when there was none), its metadata, whether it was rewritten."""

    config: CheckConfig
    current: dict
    findings: list
    baseline_path: str
    baseline_meta: dict
    yardstick: Yardstick
    updated: bool = False
    wall_s: float = 0.0

    def count(self, verdict: str) -> int:
        return sum(f.verdict == verdict for f in self.findings)

    @property
    def failures(self) -> list[Finding]:
        return [f for f in self.findings if f.fails]

    @property
    def exit_status(self) -> int:
        """``EXIT_CHANGED`` on any failing finding (never after ``--update``)."""
        return EXIT_CHANGED if self.failures and not self.updated else EXIT_OK


def run_check(config: str = "ci", baseline="results/baseline.json", update: bool = False,
              jobs: int | None = None, store=None, progress=None) -> CheckResult:
    """Load ``config``, read the baseline (missing: an error, unless ``update``), measure,
    compare; with ``update`` write the new baseline (the findings are then the diff
    against the old one, if any)."""
    t0 = time.perf_counter()
    cfg = load_config(config)
    if jobs is not None and jobs < 1:
        raise ConfigError(f"--jobs must be >= 1, got {jobs}")
    old = None
    if not update or Path(baseline).is_file():
        old = baseline_mod.read_baseline(baseline, any_version=update)
    measured = measure(cfg, jobs, store, progress)
    findings = compare(old.runs, measured.runs, cfg.tolerances) if old and old.runs else []
    meta = old.meta if old else {}
    if update:
        doc = baseline_mod.baseline_document(cfg, measured)
        baseline_mod.write_baseline(baseline, doc)
        meta = {**{k: v for k, v in doc.items() if k != "runs"},
                "environment_changes": baseline_mod.environment_changes(meta, doc)
                if old else []}
    return CheckResult(cfg, measured.runs, findings, str(baseline), meta, measured.yardstick,
                       update, time.perf_counter() - t0)


"""``rbench check``: a small fixed sweep compared with a committed baseline, for CI.

config (the ``[check]`` table) -> measure (the sweep, repeated; times in yardsticks) ->
baseline (the committed JSON) -> compare (two-sided: any move beyond tolerance fails) ->
render (text, Markdown, JUnit); :mod:`.run` ties them together.  docs/check.md
states the tolerances, the yardstick and the measured reproducibility.
"""
from rbench.check.baseline import (BASELINE_FORMAT, BASELINE_VERSION, Baseline, baseline_document, read_baseline, write_baseline)
from rbench.check.compare import (BETTER, CHANGED, FAILING, FASTER, MISSING, NEW, NOTE, SLOWER, UNREPRODUCIBLE, WITHIN, WORSE, Finding, compare, compare_run)
from rbench.check.config import DEFAULT_TOLERANCES, CheckConfig, Tolerance, load_config
from rbench.check.measure import (Measurement, decode_ranges, encode_ranges, measure, run_id, run_ids, summarize)
from rbench.check.render import (QUIET, render_junit, render_markdown, render_text, summary_line)
from rbench.check.run import EXIT_CHANGED, EXIT_ERROR, EXIT_OK, CheckResult, run_check
from rbench.check.yardstick import Yardstick

"""A check's outcome as text (the CI log), Markdown (a pull-request comment) and JUnit XML
(a CI test report)."""
from __future__ import annotations

from xml.etree import ElementTree as ET

from rbench.check.compare import FAILING, NOTE, WITHIN, Finding, largest_spread
from rbench.check.config import shown_path
from rbench.check.run import CheckResult

HEAD = ["verdict", "run", "metric", "baseline", "current", "change", "tolerance"]
QUIET = "no field moved beyond its tolerance"


def _rows(result: CheckResult, within: bool) -> list[list[str]]:
    """The findings to print: failures and notes; with ``within`` (the ``--update``
    diff) also accuracy changes within tolerance (times always move a little:
    :func:`summary_line` counts them)."""
    return [[f.verdict, f.run, f.metric, f.baseline, f.current, f.change, f.tolerance]
            for f in result.findings
            if f.verdict != WITHIN or (within and f.metric not in ("time_ratio",
                                                                    "adapter_time"))]


def summary_line(result: CheckResult) -> str:
    failing = [f for f in result.findings if f.fails]
    what = "baseline updated" if result.updated else (
        "CHANGED" if failing else "no change")
    by = {v: sum(f.verdict == v for f in failing) for v in FAILING}
    detail = ", ".join(f"{n} {v}" for v, n in by.items() if n) or "0 failing"
    moves = [max(f.factor, 1 / f.factor) for f in result.findings
             if f.factor and f.metric == "time_ratio"]
    adapter = [max(f.factor, 1 / f.factor) for f in result.findings
               if f.factor and f.metric == "adapter_time"]
    largest = (f"; largest time-ratio move x{max(moves):.2f}" if moves else "") + (
        f", adapter total x{max(adapter):.2f}" if adapter else "")
    return (f"rbench check: {what}: {len(result.current)} runs x {result.config.repeats} "
            f"repeats in {result.wall_s:.0f} s; {detail}; "
            f"{result.count(NOTE)} notes, {result.count(WITHIN)} moves within tolerance"
            f"{largest}; exit {result.exit_status}")


def _header(result: CheckResult) -> list[str]:
    m = result.baseline_meta
    stick = result.yardstick
    lines = [f"config {shown_path(result.config.sweep.path)}; time: solver time / "
             f"yardstick {stick.seconds * 1e3:.1f} ms (median of {len(stick.timings)}, "
             f"spread x{stick.spread:.2f}; median over {result.config.repeats} repeats)"
             + _against(m.get("yardstick"), stick)]
    spread = largest_spread(result.current)
    if spread:
        lines.append("largest spread between repeats: " + ", ".join(
            f"{k} {v:.3g}" for k, v in sorted(spread.items())))
    if m:
        verb = "wrote" if result.updated else "against"
        lines.append(f"baseline {verb} {result.baseline_path}: {m.get('created_at_utc')}, "
                     f"{m.get('host')} ({m.get('cpu_model')}), rbench "
                     f"{m.get('rbench_commit') or m.get('rbench_version')}")
    lines += [f"environment changed: {c}" for c in m.get("environment_changes", [])]
    return lines


def _against(old: dict | None, stick) -> str:
    """This machine's speed against the baseline's (information, never a failure)."""
    x = (old or {}).get("seconds")
    return f"; x{stick.seconds / x:.2f} the baseline's {x * 1e3:.1f} ms" if x else ""


def render_text(result: CheckResult, colour: bool = False) -> str:
    """The CI log: header, an aligned table of what moved (with ``--update`` also the
    changes within tolerance: the diff), the summary line.  ``colour``: ANSI colours on
    the verdict (only for a terminal)."""
    rows = _rows(result, within=result.updated)
    lines = _header(result)
    if rows:
        widths = [max(len(r[i]) for r in [HEAD] + rows) for i in range(len(HEAD))]
        for r in [HEAD] + rows:
            cells = [v.ljust(w) for v, w in zip(r, widths)]
            if colour and r is not HEAD:
                cells[0] = _colour(r[0], cells[0])
            lines.append("  ".join(cells).rstrip())
    elif result.baseline_meta and not result.updated:
        lines.append(QUIET)
    lines.append(summary_line(result))
    return "\n".join(lines)


def _colour(verdict: str, text: str) -> str:
    code = "31;1" if verdict in FAILING else {NOTE: "33"}.get(verdict)
    return f"\x1b[{code}m{text}\x1b[0m" if code else text


def render_markdown(result: CheckResult) -> str:
    """The same for a pull-request comment: a summary, the table, how to accept."""
    rows = _rows(result, within=result.updated)
    lines = [f"### {summary_line(result)}", ""] + [f"* {h}" for h in _header(result)] + [""]
    if rows:
        esc = lambda v: v.replace("|", "\\|")  # noqa: E731 -- run ids hold pipes
        lines += ["| " + " | ".join(HEAD) + " |", "|" + "---|" * len(HEAD)]
        lines += ["| " + " | ".join(esc(v) for v in r) + " |" for r in rows]
        lines.append("")
    elif result.baseline_meta and not result.updated:
        lines += [QUIET + ".", ""]
    if result.exit_status:
        lines.append("If the change is intended: `rbench check --update` and commit the "
                     "baseline with the diff explained.")
    return "\n".join(lines) + "\n"


def render_junit(result: CheckResult) -> str:
    """JUnit XML: one testcase per run (baseline and current) and per adapter total, a
    ``failure`` per failing finding, the rest in ``system-out``."""
    by_run: dict[str, list[Finding]] = {k: [] for k in sorted(
        set(result.current) | {f.run for f in result.findings})}
    for f in result.findings:
        by_run[f.run].append(f)
    failures = sum(any(f.fails for f in fs) for fs in by_run.values())
    suites = ET.Element("testsuites", name="rbench check")
    suite = ET.SubElement(suites, "testsuite", name="rbench check", tests=str(len(by_run)),
                          failures=str(failures), errors="0", skipped="0",
                          time=f"{result.wall_s:.3f}")
    for run, fs in by_run.items():
        m = result.current.get(run)
        case = ET.SubElement(suite, "testcase", classname="rbench.check." + run.split("|")[0],
                             name=run, time=f"{m.solver_time_s:.3f}" if m is not None
                             and m.solver_time_s is not None else "0")
        for f in fs:
            text = (f"{f.verdict}: {f.metric}: baseline {f.baseline}, current {f.current}"
                    + (f", change {f.change}" if f.change else "")
                    + (f", tolerance {f.tolerance}" if f.tolerance else ""))
            if f.fails:
                ET.SubElement(case, "failure", message=text, type=f.metric).text = text
        notes = [f"{f.verdict}: {f.metric} {f.baseline} -> {f.current} {f.change}".rstrip()
                 for f in fs if not f.fails]
        if notes:
            ET.SubElement(case, "system-out").text = "\n".join(notes)
    ET.indent(suites)
    return ET.tostring(suites, encoding="unicode", xml_declaration=True) + "\n"

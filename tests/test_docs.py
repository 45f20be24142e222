"""The documentation cannot drift from the tool: every command and code block in README.md
and docs/*.md is checked here.

* Every ``rbench ...`` line of a ``sh`` or ``console`` block is parsed by the real CLI
  (click's own parser and type checks: an option that does not exist, a bad choice or a
  missing argument fails); ``make T`` names a Makefile target; ``python benchmarks/X.py``
  names a script that exists.
* A ``console`` block (``$ command`` lines, then the output shown) is run in a scratch folder
  and its output compared with what the page shows: the same lines, numbers within 2 %
  (timings ignored), ``...`` standing for any text.  A block preceded by
  ``<!-- doc-test: parse-only (why) -->`` is only parsed (the sweeps and the check take
  minutes; their own tests run them).
* A ``python`` block preceded by ``<!-- doc-test: run -->`` runs; every other one compiles.
* A ``toml`` block parses; a sweep definition expands through ``rbench.api``.
* Every relative link resolves (file and ``#anchor``), and README links every page of docs/.
"""
from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
import tomllib
import warnings
from dataclasses import dataclass
from pathlib import Path

import click
import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")),
         ROOT / "docs" / "results" / "README.md"]      # the published comparison
MARKER = re.compile(r"<!--\s*doc-test:\s*([\w-]+)")


@dataclass(frozen=True)
class Block:
    page: Path
    line: int           # the fence's line, 1-based
    lang: str
    text: str
    marker: str | None  # the doc-test marker just above the fence

    def __str__(self):
        return f"{self.page.relative_to(ROOT)}:{self.line}"


def blocks(page: Path) -> list[Block]:
    """The fenced code blocks of ``page``."""
    lines, out, i = page.read_text(encoding="utf-8").split("\n"), [], 0
    while i < len(lines):
        m = re.match(r"^```(\w*)\s*$", lines[i])
        if m and m.group(1):
            j = next(k for k in range(i + 1, len(lines)) if lines[k].startswith("```"))
            prev = lines[i - 1] if i else ""
            mk = MARKER.search(prev)
            out.append(Block(page, i + 1, m.group(1), "\n".join(lines[i + 1:j]),
                             mk.group(1) if mk else None))
            i = j
        i += 1
    return out


ALL = [b for p in PAGES for b in blocks(p)]


def commands(block: Block) -> list[str]:
    """The shell commands of a block: ``$ `` lines of a console block, every non-comment
    line of an sh block, split at ``&&``, trailing comments removed."""
    rows = block.text.split("\n")
    if block.lang == "console":
        rows = [r[2:] for r in rows if r.startswith("$ ")]
    out = []
    for r in rows:
        r = re.sub(r"\s+#.*$", "", r).strip()
        if r and not r.startswith("#"):
            out += [c.strip() for c in r.split("&&")]
    return out


def _targets() -> set[str]:
    text = (ROOT / "Makefile").read_text(encoding="utf-8")
    return set(re.findall(r"^([\w.-]+):", text, flags=re.M))


def parse_rbench(args: list[str]) -> None:
    """Parse ``rbench ARGS`` with the real command tree, invoking nothing."""
    from rbench.cli import main

    def rest(ctx):                   # the tokens a group leaves to its subcommand
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            return [*ctx.protected_args, *ctx.args]

    ctx = main.make_context("rbench", list(args))
    cmd, left = main, rest(ctx)
    while isinstance(cmd, click.Group) and left:
        name, sub, left = cmd.resolve_command(ctx, left)
        ctx = sub.make_context(name, left, parent=ctx)
        cmd, left = sub, (rest(ctx) if isinstance(sub, click.Group) else [])


def check_command(cmd: str, where: Block) -> None:
    words = shlex.split(cmd)
    if not words or "=" in words[0] or words[0] in ("export", "cd", "cat", "ls"):
        return
    if words[0] == "rbench":
        if "--help" in words or "-h" in words or "--version" in words:
            return
        try:
            parse_rbench(words[1:])
        except click.ClickException as exc:
            pytest.fail(f"{where}: `{cmd}`: {exc.format_message()}")
    elif words[0] == "make":
        missing = [t for t in words[1:] if "=" not in t and t not in _targets()]
        assert not missing, f"{where}: `{cmd}`: no Makefile target {missing}"
    elif words[0] == "python":
        assert (ROOT / words[1]).is_file(), f"{where}: `{cmd}`: no file {words[1]}"
    else:
        pytest.fail(f"{where}: `{cmd}`: the documentation test does not know `{words[0]}`")


@pytest.mark.parametrize("block", [b for b in ALL if b.lang in ("sh", "console")], ids=str)
def test_commands_parse(block):
    for cmd in commands(block):
        check_command(cmd, block)


# -- console blocks: run, compare ------------------------------------------------------
NUM = re.compile(r"[-+]?\d+(?:\.\d+)?(?:e[-+]?\d+)?")
TIME = re.compile(r"\(?[-+]?\d+(?:\.\d+)?(?:e[-+]?\d+)? s\b(?: so far)?")


def _tokens(line: str):
    line = TIME.sub("<time>", line)
    parts = NUM.split(line)
    return parts, [float(x) for x in NUM.findall(line)]


def line_matches(shown: str, got: str) -> bool:
    """``got`` is ``shown`` up to timings, numbers within 2 % (integers also +-1) and
    ``...`` for any text."""
    if "..." in shown:
        pat = ".*".join(re.escape(TIME.sub("<time>", p)) for p in shown.split("..."))
        return re.fullmatch(pat, TIME.sub("<time>", got)) is not None
    (ts, ns), (tg, ng) = _tokens(shown), _tokens(got)
    if ts != tg or len(ns) != len(ng):
        return False
    return all(abs(a - b) <= 0.02 * max(abs(a), abs(b)) + (1 if a == int(a) and b == int(b) else 0)
               for a, b in zip(ns, ng))


def expected_output(block: Block) -> list[str]:
    return [r for r in block.text.split("\n") if not r.startswith("$ ")]


def compare(shown: list[str], got: list[str]) -> str | None:
    """None when ``got`` shows as ``shown`` (a line ``...`` alone skips any lines), else
    what differs."""
    i = 0
    for k, s in enumerate(shown):
        if s.strip() == "...":
            nxt = shown[k + 1] if k + 1 < len(shown) else None
            while i < len(got) and (nxt is None or not line_matches(nxt, got[i])):
                i += 1
            continue
        if i >= len(got):
            return f"missing: {s!r}"
        if not line_matches(s, got[i]):
            return f"shown:  {s!r}\nactual: {got[i]!r}"
        i += 1
    return None if i == len(got) else f"extra output: {got[i]!r}"


SHARED = "../shared/datasets"
"""Where a page's commands find the public data; the test puts the data folder in its place."""
RUN = [b for b in ALL if b.lang == "console" and b.marker != "parse-only"]


@pytest.mark.parametrize("block", RUN, ids=str)
def test_console_output(block, tmp_path, request):
    script = "\n".join(commands(block))
    needs_data = SHARED in script
    if needs_data:                   # skips without the public data (fails under RBENCH_REQUIRE_DATA)
        script = script.replace(SHARED, str(request.getfixturevalue("data_dir")))
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    shim = bin_dir / "rbench"
    shim.write_text(f'#!/bin/sh\nexec "{sys.executable}" -m rbench.cli "$@"\n')
    shim.chmod(0o755)
    env = {**os.environ, "PATH": f"{bin_dir}{os.pathsep}{os.environ['PATH']}",
           "PYTHONPATH": str(ROOT), "COLUMNS": "200"}
    if not needs_data:
        env["RBENCH_DATA_PATH"] = ""
    proc = subprocess.run(["bash", "-e", "-c", script], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, f"{block}: exit {proc.returncode}\n{proc.stderr[-2000:]}"
    diff = compare(expected_output(block), proc.stdout.rstrip("\n").split("\n"))
    assert diff is None, f"{block}: the page's output is not what the command prints\n{diff}"


def test_comparison_rules():
    """The comparison can fail: a changed word, a number off by more than 2 %, a missing or
    an extra line; timings and `...` are free."""
    assert line_matches("ATE 0.2495 m  time 5.365 s", "ATE 0.2496 m  time 9.1 s")
    assert not line_matches("ATE 0.2495 m", "ATE 0.31 m")
    assert not line_matches("status converged", "status diverged")
    assert line_matches("(reference: user-file .../x.txt)", "(reference: user-file /a/b/x.txt)")
    assert line_matches("iterations 267", "iterations 268")
    assert compare(["a 1", "...", "z 2"], ["a 1", "b", "c", "z 2"]) is None
    assert compare(["a 1"], ["a 1", "b"]) is not None
    assert compare(["a 1", "b"], ["a 1"]) is not None


# -- python, toml ----------------------------------------------------------------------
@pytest.mark.parametrize("block", [b for b in ALL if b.lang == "python"], ids=str)
def test_python_blocks(block, tmp_path):
    compile(block.text, str(block), "exec")
    if block.marker != "run":
        return
    env = {**os.environ, "PYTHONPATH": str(ROOT), "RBENCH_DATA_PATH": ""}
    proc = subprocess.run([sys.executable, "-c", block.text], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, f"{block}:\n{proc.stderr[-2000:]}"


@pytest.mark.parametrize("block", [b for b in ALL if b.lang == "toml"], ids=str)
def test_toml_blocks(block):
    from rbench import api

    definition = tomllib.loads(block.text)
    if "datasets" in definition and "methods" in definition:
        assert api.expand_sweep(definition, path=str(block)), f"{block}: no runs"


# -- links -----------------------------------------------------------------------------
def anchors(page: Path) -> set[str]:
    """GitHub's heading anchors of ``page``."""
    out = set()
    for line in page.read_text(encoding="utf-8").split("\n"):
        m = re.match(r"^#{1,6} (.*)", line)
        if m:
            out.add(re.sub(r"[^\w\- ]", "", m.group(1).strip().lower()).replace(" ", "-"))
    return out


LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")


def test_links_resolve():
    bad = []
    for page in PAGES:
        text = re.sub(r"```.*?```", "", page.read_text(encoding="utf-8"), flags=re.S)
        for target in LINK.findall(text):
            if re.match(r"\w+://", target):
                continue
            path, _, anchor = target.partition("#")
            dest = (page.parent / path).resolve() if path else page
            if not dest.exists():
                bad.append(f"{page.relative_to(ROOT)}: {target}: no such file")
            elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
                bad.append(f"{page.relative_to(ROOT)}: {target}: no such heading")
    assert not bad, "\n".join(bad)


def test_readme_links_every_page():
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    linked = {Path(t.partition("#")[0]).name for t in LINK.findall(readme)}
    missing = [p.name for p in PAGES[1:] if p.name not in linked]
    assert not missing, f"README.md links no {missing}"


def test_readme_is_short():
    n = len((ROOT / "README.md").read_text(encoding="utf-8").split("\n"))
    assert n <= 300, f"README.md has {n} lines; the reference belongs in docs/"

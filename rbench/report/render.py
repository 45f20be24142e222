"""Tables as Markdown, LaTeX and HTML text (:class:`rbench.report.tables.Table`)."""
from __future__ import annotations

import html

from rbench.report.tables import Table


def _md_escape(s: str) -> str:
    return s.replace("|", "\\|")


def markdown(t: Table) -> str:
    lines = [f"### {t.title}", "",
             "| " + " | ".join(_md_escape(h) for h in t.header) + " |",
             "|" + "---|" * len(t.header)]
    lines += ["| " + " | ".join(_md_escape(c) for c in row) + " |" for row in t.rows]
    lines.append("")
    lines += [f"*{_md_escape(n)}*  " for n in t.notes]
    return "\n".join(lines) + "\n"


_LATEX = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#",
          "_": r"\_", "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}",
          "^": r"\textasciicircum{}", "<": r"$<$", ">": r"$>$", "†": r"$^\dagger$", "–": "--", "✗": "x"}


def latex_escape(s: str) -> str:
    return "".join(_LATEX.get(ch, ch) for ch in s)


def latex(t: Table) -> str:
    cols = "l" * len(t.header)
    out = [r"\begin{table}[htbp]", r"\centering", r"\scriptsize",
           rf"\caption{{{latex_escape(t.title)}}}", rf"\label{{tab:{t.anchor}}}",
           rf"\begin{{tabular}}{{{cols}}}", r"\toprule",
           " & ".join(latex_escape(h) for h in t.header) + r" \\", r"\midrule"]
    out += [" & ".join(latex_escape(c) for c in row) + r" \\" for row in t.rows]
    out += [r"\bottomrule", r"\end{tabular}"]
    out += [rf"\par\smallskip{{\footnotesize {latex_escape(n)}}}" for n in t.notes]
    out.append(r"\end{table}")
    return "\n".join(out) + "\n"


def html_table(t: Table) -> str:
    e = html.escape
    head = "".join(f'<th scope="col">{e(h)}</th>' for h in t.header)
    body = "".join("<tr>" + "".join(f"<td>{e(c)}</td>" for c in row) + "</tr>"
                   for row in t.rows)
    notes = "".join(f'<p class="note">{e(n)}</p>' for n in t.notes)
    return (f'<section id="{e(t.anchor)}"><h3>{e(t.title)}</h3>'
            f'<table class="sortable"><thead><tr>{head}</tr></thead>'
            f"<tbody>{body}</tbody></table>{notes}</section>\n")

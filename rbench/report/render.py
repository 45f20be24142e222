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
          "^": r"\textasciicircum{}", "<": r"$<$", ">": r"$>$", "†": r"$^\dagger$", "–": "--", "✗": "x",
          "‡": r"$^\ddagger$", "≤": r"$\le$", "≥": r"$\ge$", "×": r"$\times$",
          "±": r"$\pm$", "μ": r"$\mu$", "χ": r"$\chi$", "²": r"$^2$", "—": "---"}


def latex_escape(s: str) -> str:
    """``s`` as LaTeX text (pdflatex: the special characters and the few non-ASCII ones
    the report writes)."""
    return "".join(_LATEX.get(ch, ch) for ch in s)


#: a table whose widest cells add up to more characters than this (at ``\scriptsize`` on
#: the report's 17 cm line) gets wrapping columns, as wide as their widest cells
LATEX_LINE_CHARS = 110


def _latex_columns(t: Table) -> str:
    """``lll`` for a table that fits the line, else ragged-right ``p`` columns (package
    array) sharing 90 % of the line by their widest cells."""
    widths = [max(len(c) for c in col) for col in zip(t.header, *t.rows)]
    total = sum(widths)
    if total <= LATEX_LINE_CHARS:
        return "l" * len(widths)
    return "".join(rf">{{\raggedright\arraybackslash}}p{{{0.9 * w / total:.3f}\linewidth}}"
                   for w in widths)


def latex(t: Table) -> str:
    """A booktabs ``table`` environment of ``t`` (needs booktabs and array)."""
    cols = _latex_columns(t)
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

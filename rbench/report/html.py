"""One self-contained HTML page: figures embedded as base64 PNG, tables sortable by a few
lines of inline JavaScript (click a header), no network access."""
from __future__ import annotations

import base64
import html
from pathlib import Path
from typing import Sequence

from rbench.report import render
from rbench.report.tables import Table

_CSS = """
body{font-family:system-ui,sans-serif;margin:1.5em auto;max-width:1200px;padding:0 1em;color:#222}
table{border-collapse:collapse;margin:.5em 0;font-size:.85em}
th,td{border:1px solid #ccc;padding:.25em .5em;text-align:left;vertical-align:top}
th{background:#f2f2f2;cursor:pointer;user-select:none}
th.asc::after{content:" \\25B2"}th.desc::after{content:" \\25BC"}
p.note{font-size:.8em;color:#555;margin:.2em 0}
figure{display:inline-block;margin:.5em;vertical-align:top}
figure img{max-width:560px;height:auto;border:1px solid #eee}
figcaption{font-size:.8em;color:#555;max-width:560px}
nav a{margin-right:1em}
"""

_JS = """
function cellKey(td){var t=td.textContent.trim();var m=t.match(/^[-+]?[0-9]*\\.?[0-9]+(e[-+]?[0-9]+)?/i);
 if(m){return [0,parseFloat(m[0])];}var f=t.match(/^(\\d+)\\/(\\d+)/);if(f){return [0,f[1]/Math.max(1,f[2])];}
 return [1,t.toLowerCase()];}
function sortTable(th){var table=th.closest('table');var idx=Array.prototype.indexOf.call(th.parentNode.children,th);
 var asc=!th.classList.contains('asc');th.parentNode.querySelectorAll('th').forEach(function(h){h.classList.remove('asc','desc');});
 th.classList.add(asc?'asc':'desc');var body=table.tBodies[0];var rows=Array.prototype.slice.call(body.rows);
 rows.sort(function(a,b){var x=cellKey(a.cells[idx]),y=cellKey(b.cells[idx]);
  if(x[0]!==y[0]){return x[0]-y[0];}var r=x[1]<y[1]?-1:(x[1]>y[1]?1:0);return asc?r:-r;});
 rows.forEach(function(r){body.appendChild(r);});}
document.querySelectorAll('table.sortable th').forEach(function(th){th.addEventListener('click',function(){sortTable(th);});});
"""


def image_tag(png: Path, alt: str) -> str:
    data = base64.b64encode(png.read_bytes()).decode("ascii")
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{data}">'


def page(title: str, intro: Sequence[str], summary: Table | None,
         sections: Sequence[tuple[str, Sequence[Table], Sequence[tuple[Path, str]]]],
         extra_tables: Sequence[Table] = ()) -> str:
    """``sections``: ``(heading, tables, [(png, caption)])`` per dataset."""
    e = html.escape
    out = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
           f"<title>{e(title)}</title><style>{_CSS}</style></head><body>",
           f"<h1>{e(title)}</h1>"]
    out += [f"<p>{e(p)}</p>" for p in intro]
    nav = "".join(f'<a href="#ds-{i}">{e(h)}</a>' for i, (h, _, _) in enumerate(sections))
    out.append(f"<nav>{nav}</nav>")
    if summary is not None:
        out.append(render.html_table(summary))
    for t in extra_tables:
        out.append(render.html_table(t))
    for i, (heading, tables, figures) in enumerate(sections):
        out.append(f'<h2 id="ds-{i}">{e(heading)}</h2><div class="figures">')
        for png, caption in figures:
            out.append(f"<figure>{image_tag(png, caption)}<figcaption>{e(caption)}"
                       "</figcaption></figure>")
        out.append("</div>")
        out += [render.html_table(t) for t in tables]
    out.append(f"<script>{_JS}</script></body></html>")
    return "\n".join(out) + "\n"

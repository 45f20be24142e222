"""One self-contained HTML page: figures embedded as base64 PNG, tables sortable by a few
lines of inline JavaScript (click a header), no network access.

A figure is shown at its drawn size, one figure inch per CSS inch (96 px; its width from
the PNG's pixels and dpi, :func:`png_info`), so its text is as large on the page as
:mod:`.plots` drew it (at least 9 pt); the page is wide enough (1280 px) for two
one-panel figures side by side or one row of panels, and shrinks them only in a narrower
window."""
from __future__ import annotations

import base64
import dataclasses
import html
import math
from pathlib import Path
from typing import Sequence

from rbench.report import render
from rbench.report.tables import Table

_CSS = """
body{font-family:system-ui,sans-serif;margin:1.5em auto;max-width:1280px;padding:0 1em;color:#222}
table{border-collapse:collapse;margin:.5em 0;font-size:.85em}
th,td{border:1px solid #ccc;padding:.25em .5em;text-align:left;vertical-align:top}
th{background:#f2f2f2;cursor:pointer;user-select:none}
th.asc::after{content:" \\25B2"}th.desc::after{content:" \\25BC"}
p.note{font-size:.8em;color:#555;margin:.2em 0}
figure{display:inline-block;margin:.5em;vertical-align:top;max-width:100%}
figure img{max-width:100%;height:auto;border:1px solid #eee;box-sizing:border-box}
figcaption{font-size:.8em;color:#555}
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


CSS_PX_PER_IN = 96


@dataclasses.dataclass(frozen=True)
class PngInfo:
    width_in: float           # the drawn width (pixels / dpi)
    height_in: float
    min_font_pt: float | None  # the smallest text, as :func:`plots.save` recorded it


def png_info(png: Path) -> PngInfo:
    """A figure's drawn size and smallest text size, from its PNG (Pillow reads it)."""
    from PIL import Image

    with Image.open(png) as im:
        dpi = float((im.info.get("dpi") or (CSS_PX_PER_IN,))[0]) or CSS_PX_PER_IN
        font = im.info.get("rbench-min-font-pt")
        return PngInfo(im.width / dpi, im.height / dpi, float(font) if font else None)


def _css_width(info: PngInfo) -> int:
    """The figure's drawn width in CSS px, rounded up (never shown below its size)."""
    return math.ceil(info.width_in * CSS_PX_PER_IN - 1e-6)


def image_tag(png: Path, alt: str, info: PngInfo | None = None) -> str:
    """``<img>`` at the figure's drawn size (``width`` in CSS px; ``data-font-pt``: its
    smallest text at that size)."""
    info = info or png_info(png)
    data = base64.b64encode(png.read_bytes()).decode("ascii")
    font = "" if info.min_font_pt is None else f' data-font-pt="{info.min_font_pt:g}"'
    return (f'<img alt="{html.escape(alt)}" width="{_css_width(info)}"'
            f'{font} src="data:image/png;base64,{data}">')


def figure_tag(png: Path, caption: str) -> str:
    """A ``<figure>`` as wide as its image, so that the caption wraps under it."""
    info = png_info(png)
    return (f'<figure style="width:{_css_width(info)}px">'
            f"{image_tag(png, caption, info)}"
            f"<figcaption>{html.escape(caption)}</figcaption></figure>")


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
        out += [figure_tag(png, caption) for png, caption in figures]
        out.append("</div>")
        out += [render.html_table(t) for t in tables]
    out.append(f"<script>{_JS}</script></body></html>")
    return "\n".join(out) + "\n"

"""Report figures (matplotlib, Agg backend), each written as PNG and SVG.

Colours: Okabe & Ito's colour-blind-safe palette, one colour per *method* fixed for the
whole report (:func:`method_colors`: sorted method names, so the same method has the same
colour in every figure and every report of the same methods); adapters differ by line
style, line width, marker, marker size and fill (:data:`ADAPTER_STYLES`: a large hollow
marker on a thick line, then a small filled one on a thin dashed line, ...), so adapters
that agree draw one inside the other instead of one hiding the other.  A cell with failed
runs gets a hollow marker on the x axis with the failure count; a band is the
inter-quartile range over seeds.  The x axis is the outlier ratio R = outliers / loop
closures, with the outlier count n on a top axis (both of the literature's conventions).

Sizes: a figure is drawn at the size the HTML page shows it (one figure inch = one CSS
inch, :mod:`.html`): :data:`COLUMN_WIDTH_IN` for one panel (two side by side on the page),
at most :data:`PAGE_WIDTH_IN` for a row of panels, and no text below :data:`MIN_FONT_PT`
(:func:`_plt` sets the sizes; :func:`save` records the smallest in the PNG).
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence

import numpy as np
import pandas as pd

from rbench.report.tables import counts_text

OKABE_ITO = ["#0072B2", "#E69F00", "#009E73", "#D55E00", "#CC79A7", "#56B4E9", "#F0E442",
             "#000000"]
#: per adapter (sorted names): line style, line width, marker, marker size, filled, and
#: the words for the line and the marker
ADAPTER_STYLES = [("-", 2.6, "o", 10, False, "solid thick line", "large hollow circles"),
                  ("--", 1.3, "s", 4.5, True, "dashed line", "small filled squares"),
                  (":", 1.8, "^", 8, False, "dotted line", "hollow triangles"),
                  ("-.", 1.0, "D", 3.5, True, "dash-dotted line", "small filled diamonds"),
                  ((0, (5, 1)), 1.5, "v", 7, False, "densely dashed line",
                   "hollow down triangles")]
REJECTED = "#D55E00"      # vermillion: rejected loop closures
FALSE_ACCEPT = "#CC79A7"  # reddish purple, thick: outliers the method accepted
ACCEPTED = "#9a9a9a"      # grey: accepted loop closures
REFERENCE = "#000000"
ESTIMATE = "#0072B2"
#: what a caption calls each colour the trajectory overlay draws (tests check the hue)
COLOR_NAMES = {REJECTED: "orange", FALSE_ACCEPT: "pink-purple", ACCEPTED: "grey",
               REFERENCE: "black", ESTIMATE: "blue"}
TRAJECTORY_KEY = (f"reference ({COLOR_NAMES[REFERENCE]}) vs estimate "
                  f"({COLOR_NAMES[ESTIMATE]}, aligned); loop closures accepted "
                  f"{COLOR_NAMES[ACCEPTED]}, rejected {COLOR_NAMES[REJECTED]}, accepted "
                  f"outliers (false accepts) thick {COLOR_NAMES[FALSE_ACCEPT]}")

DPI = 120
MIN_FONT_PT = 9.0
COLUMN_WIDTH_IN = 5.8     # one panel: two side by side on the page (html: 1280 px wide)
PAGE_WIDTH_IN = 11.7      # a row of panels: the page's width
PANEL_WIDTH_IN = PAGE_WIDTH_IN / 3
FONT_SIZES = {"font.size": 10, "axes.titlesize": 10.5, "axes.labelsize": 10,
              "xtick.labelsize": MIN_FONT_PT, "ytick.labelsize": MIN_FONT_PT,
              "legend.fontsize": MIN_FONT_PT, "legend.title_fontsize": MIN_FONT_PT,
              "figure.titlesize": 11, "figure.labelsize": 10}
MIN_FONT_KEY = "rbench-min-font-pt"   # the PNG text chunk with the smallest text size


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    matplotlib.rcParams.update(FONT_SIZES)
    return plt


def method_colors(methods: Sequence[str]) -> dict[str, str]:
    return {m: OKABE_ITO[i % len(OKABE_ITO)] for i, m in enumerate(sorted(set(methods)))}


def adapter_styles(adapters: Sequence[str]) -> dict[str, tuple]:
    return {a: ADAPTER_STYLES[i % len(ADAPTER_STYLES)]
            for i, a in enumerate(sorted(set(adapters)))}


def line_style(style: tuple, color: str, markers: bool = True) -> dict:
    """``ax.plot`` keywords of an :data:`ADAPTER_STYLES` entry in ``color``; the larger
    marker lies below (lower ``zorder``)."""
    ls, lw, mk, size, filled = style[:5]
    kw = {"linestyle": ls, "linewidth": lw, "color": color, "zorder": 3 - size / 20}
    if markers:
        kw.update(marker=mk, markersize=size, markeredgewidth=1.4 if not filled else 1.0,
                  markerfacecolor=color if filled else "none")
    return kw


def styles_text(styles: dict[str, tuple], lines: bool = True) -> str:
    """``gtsam: solid thick line, large hollow circles; numpy: ...`` for a caption (the
    markers alone without ``lines``)."""
    return "; ".join(f"{a}: {', '.join(st[5:] if lines else st[6:])}"
                     for a, st in styles.items())


def coinciding(cell_df: pd.DataFrame, dataset: str, column: str,
               rtol: float = 0.01) -> list[str]:
    """The methods of ``dataset`` run on more than one adapter whose ``column`` agrees
    within ``rtol`` (relative) across the adapters at every level: their lines coincide."""
    d = cell_df[cell_df["dataset"] == dataset]
    out = []
    for m, g in d.groupby("method", sort=True):
        if g["adapter"].nunique() < 2:
            continue
        same = True
        for _, lv in g.groupby("level"):
            vals = [float(v) for v in lv[column] if v is not None and not pd.isna(v)]
            if len(vals) != len(lv) or (vals and max(vals) - min(vals)
                                        > rtol * max(abs(v) for v in vals)):
                same = False
        if same:
            out.append(m)
    return out


def text_sizes(fig, drawn: bool = False) -> list[float]:
    """The distinct font sizes (pt) of every non-empty text ``fig`` shows (drawn first
    unless ``drawn``: tick labels exist only once it is)."""
    from matplotlib.text import Text

    if not drawn:
        fig.draw_without_rendering()
    return sorted({float(t.get_fontsize()) for t in fig.findobj(Text)
                   if t.get_visible() and t.get_text().strip()
                   and (t.axes is None or t.axes.get_visible())})


def save(fig, out_dir: Path, stem: str, exts: Sequence[str] = ("png", "svg")) -> list[Path]:
    """``stem.<ext>`` for each of ``exts`` (PNG at :data:`DPI`, with its smallest text
    size under :data:`MIN_FONT_KEY`; SVG; PDF for LaTeX) in ``out_dir``; closes the
    figure."""
    out_dir.mkdir(parents=True, exist_ok=True)
    meta = {"svg": {"Date": None}, "pdf": {"CreationDate": None, "ModDate": None}}
    paths = {}
    for ext in sorted(exts, key=lambda e: e == "png"):   # PNG last: the others drew it
        if ext == "png":
            small = min(text_sizes(fig, drawn=len(paths) > 0), default=0.0)
            meta["png"] = {MIN_FONT_KEY: f"{small:g}"}
        paths[ext] = out_dir / f"{stem}.{ext}"
        fig.savefig(paths[ext], dpi=DPI, bbox_inches="tight", metadata=meta.get(ext))
    _plt().close(fig)
    return [paths[ext] for ext in exts]


RATIO_AXIS = "outlier ratio R = outliers / loop closures"


def _x(ratios) -> list[float]:
    return [np.nan if r is None else float(r) for r in ratios]


def _count_axis(ax, cells_: pd.DataFrame, label: str | None = "outliers n") -> None:
    """A top x axis with the outlier count n of each level at its R."""
    counts: dict[float, list] = {}
    for r, n in zip(_x(cells_["ratio"]), cells_["outliers"]):
        if math.isfinite(r) and n is not None and not (isinstance(n, float) and math.isnan(n)):
            counts.setdefault(r, []).append(n)
    if not counts:
        return
    xs = sorted(counts)
    top = ax.secondary_xaxis("top")
    top.set_xticks(xs, labels=[counts_text(counts[x]) for x in xs])
    if label:
        top.set_xlabel(label)


def _failure_markers(ax, xs, cells_, color, marker, y):
    for x, c in zip(xs, cells_):
        if c["failed"]:
            ax.plot([x], [y], marker=marker, markerfacecolor="none", color=color,
                    markersize=9, linestyle="none", clip_on=False)
            ax.annotate(f"{c['failed']}✗", (x, y), textcoords="offset points", xytext=(4, 4),
                        color=color)


def metric_vs_ratio(cell_df: pd.DataFrame, dataset: str, column: str, ylabel: str,
                    out_dir: Path, stem: str, colors: dict, styles: dict, log: bool = False,
                    band: tuple[str, str] | None = None, methods: Sequence[str] | None = None,
                    title: str | None = None, ylim=None,
                    exts: Sequence[str] = ("png", "svg")) -> list[Path]:
    """One line per method x adapter of ``column`` against the outlier ratio (legend
    below the axes, so that it hides no line)."""
    plt = _plt()
    d = cell_df[cell_df["dataset"] == dataset]
    if methods is not None:
        d = d[d["method"].isin(methods)]
    fig, ax = plt.subplots(figsize=(COLUMN_WIDTH_IN, 5.2), layout="constrained")
    fail_y = None
    if log:
        vals = [v for v in d[column] if v is not None and v > 0]
        fail_y = min(vals) / 2 if vals else 1e-3
    elif ylim is not None:
        fail_y = ylim[0]
    for (m, a), g in d.groupby(["method", "adapter"], sort=True):
        g = g.sort_values("ratio")
        col, kw = colors[m], line_style(styles[a], colors[m])
        recs = g.to_dict("records")
        if all(c["runs"] == 0 for c in recs):     # the adapter does not support the method
            ax.plot([], [], **kw, label=f"{m} @ {a}: unsupported")
            continue
        xs = _x(g["ratio"])
        ys = [np.nan if c[column] is None else float(c[column]) for c in recs]
        if log:
            ys = [y if y > 0 else np.nan for y in ys]
        ax.plot(xs, ys, **kw, label=f"{m} @ {a}")
        if band is not None:
            lo = [np.nan if c[band[0]] is None else float(c[band[0]]) for c in recs]
            hi = [np.nan if c[band[1]] is None else float(c[band[1]]) for c in recs]
            ax.fill_between(xs, lo, hi, color=col, alpha=0.15, linewidth=0)
        _failure_markers(ax, xs, recs, col, styles[a][2],
                         fail_y if fail_y is not None else 0.0)
    if ylim is not None:
        ax.set_ylim(*ylim)
    if log:
        ax.set_yscale("log")
        _plain_log_ticks(ax)
    ax.set_xlabel(RATIO_AXIS)
    _count_axis(ax, d)
    ax.set_ylabel(ylabel)
    ax.set_title(title or f"{dataset}: {ylabel}")
    ax.grid(True, which="both", alpha=0.3)
    fig.legend(ncol=2, loc="outside lower center")
    return save(fig, out_dir, stem, exts)


def crosslib_panel(cell_df: pd.DataFrame, dataset: str, out_dir: Path, stem: str,
                   colors: dict, styles: dict,
                   exts: Sequence[str] = ("png", "svg")) -> list[Path]:
    """Same method, every adapter: one panel per method (median ATE, log y)."""
    plt = _plt()
    d = cell_df[cell_df["dataset"] == dataset]
    methods = sorted(set(d["method"]))
    n = len(methods)
    cols = min(n, 3)
    rows_ = math.ceil(n / cols)
    fig, axes = plt.subplots(rows_, cols, figsize=(PANEL_WIDTH_IN * cols, 3.2 * rows_),
                             squeeze=False, sharex=True, layout="constrained")
    for ax, m in zip(axes.flat, methods):
        g = d[d["method"] == m]
        for a, ga in g.groupby("adapter", sort=True):
            ga = ga.sort_values("ratio")
            ys = [np.nan if v is None or v <= 0 else float(v) for v in ga["ate_median_m"]]
            ax.plot(_x(ga["ratio"]), ys, **line_style(styles[a], colors[m]), label=a)
            if (ga["unsupported"] > 0).any() and ga["finished"].sum() == 0:
                ax.text(0.5, 0.5, f"{a}: unsupported", transform=ax.transAxes, ha="center")
        ax.set_yscale("log")
        _count_axis(ax, g, None)
        ax.set_title(m)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
        _plain_log_ticks(ax)
    for ax in list(axes.flat)[n:]:
        ax.set_visible(False)
    fig.supxlabel(RATIO_AXIS + " (top axes: outliers n)")
    fig.supylabel("median ATE (m)")
    fig.suptitle(f"{dataset}: each method through every adapter")
    return save(fig, out_dir, stem, exts)


def time_vs_accuracy(cell_df: pd.DataFrame, dataset: str, out_dir: Path, stem: str,
                     colors: dict, styles: dict,
                     exts: Sequence[str] = ("png", "svg")) -> list[Path] | None:
    """Median solver time against median ATE, one point per method x adapter, one panel
    per outlier level (both axes log; lower left is better): what each method costs for
    what it gets.  None when no cell of ``dataset`` has both numbers."""
    from matplotlib.ticker import NullFormatter

    from rbench.report.tables import level_label, ordered_levels

    PLAIN = _plain_formatter()

    plt = _plt()
    d = cell_df[cell_df["dataset"] == dataset]
    d = d[[t is not None and a is not None and t > 0 and a > 0
           for t, a in zip(d["solver_time_s"], d["ate_median_m"])]]
    if d.empty:
        return None
    levels = ordered_levels(d)
    cols = min(len(levels), 3)
    rows_ = math.ceil(len(levels) / cols)
    fig, axes = plt.subplots(rows_, cols, figsize=(PANEL_WIDTH_IN * cols, 3.4 * rows_ + 1.2),
                             squeeze=False, layout="constrained")
    for ax, lvl in zip(axes.flat, levels):
        g = d[d["level"] == lvl]
        for c in g.to_dict("records"):
            kw = line_style(styles[c["adapter"]], colors[c["method"]])
            ax.plot([c["solver_time_s"]], [c["ate_median_m"]], **{**kw, "linestyle": "none"},
                    alpha=0.85, label=f"{c['method']} @ {c['adapter']}")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_title(level_label(lvl, c["ratio"], [c["outliers"]]))
        ax.grid(True, which="both", alpha=0.3)
        _plain_log_ticks(ax)                       # y; x: decades only (labels would pile up)
        ax.xaxis.set_major_formatter(PLAIN)
        ax.xaxis.set_minor_formatter(NullFormatter())
    for ax in list(axes.flat)[len(levels):]:
        ax.set_visible(False)
    handles = {h.get_label(): h for ax in axes.flat for h in ax.get_lines()}
    fig.legend(list(handles.values()), list(handles), ncol=min(cols + 1, 4),
               loc="outside lower center")
    for ax in list(axes.flat)[:len(levels)]:   # a supxlabel would lie under the legend
        ax.set_xlabel("median solver time (s)")
    fig.supylabel("median ATE (m)")
    fig.suptitle(f"{dataset}: time against accuracy (lower left is better)")
    return save(fig, out_dir, stem, exts)


def _plain_formatter():
    """Tick labels as plain numbers (``0.1``, ``10``): matplotlib's log labels are
    ``10^k`` with the exponent drawn at 70 %, under the 9 pt minimum."""
    from matplotlib.ticker import FuncFormatter

    return FuncFormatter(lambda v, _: f"{v:g}")


def _plain_log_ticks(ax) -> None:
    """Readable labels on a log y axis: plain numbers on the decades
    (:func:`_plain_formatter`), a range of at least a factor 2.25 (lines that
    agree to 1e-6 look flat, not far apart); within a decade (no major tick in range) the minor
    ticks get plain ``%.3g`` labels, otherwise none (matplotlib's default mantissa x 10^e
    labels pile up on near-constant lines)."""
    from matplotlib.ticker import FuncFormatter, NullFormatter

    ax.yaxis.set_major_formatter(_plain_formatter())
    lo, hi = ax.get_ylim()
    if lo > 0 and hi / lo < 2.25:   # at least a factor 2.25: no magnified 1e-6 differences
        mid = math.sqrt(lo * hi)
        lo, hi = mid / 1.5, mid * 1.5
        ax.set_ylim(lo, hi)
    narrow = lo > 0 and hi / lo < 10
    ax.yaxis.set_minor_formatter(FuncFormatter(lambda v, _: f"{v:.3g}") if narrow
                                 else NullFormatter())


# ------------------------------------------------------------------------------ trajectories
def _kabsch(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """``src`` rigidly aligned onto ``dst`` (positions, no scale)."""
    ms, md = src.mean(0), dst.mean(0)
    S = (dst - md).T @ (src - ms)
    U, _, Vt = np.linalg.svd(S)
    D = np.eye(src.shape[1])
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        D[-1, -1] = -1.0
    R = U @ D @ Vt
    return (src - ms) @ R.T + md


def trajectory_overlay(est_xyz: np.ndarray, ref_xyz: np.ndarray | None, ids: np.ndarray,
                       weights: pd.DataFrame | None, out_dir: Path, stem: str,
                       title: str, dim: int,
                       exts: Sequence[str] = ("png", "svg")) -> list[Path]:
    """Reference vs estimate (aligned onto the reference), loop closures drawn between the
    estimate's poses (:data:`TRAJECTORY_KEY`: accepted grey, rejected orange, accepted
    outliers thick pink-purple).  3D is shown as its x-y projection next to x-z, a row as
    wide as the page; the title is wrapped to the figure's width."""
    import textwrap

    plt = _plt()
    est = est_xyz[:, :dim]
    if ref_xyz is not None:
        est = _kabsch(est, ref_xyz[:, :dim])
    views = [(0, 1)] if dim == 2 else [(0, 1), (0, 2)]
    width = COLUMN_WIDTH_IN * len(views)
    fig, axes = plt.subplots(1, len(views), figsize=(width, 5.4), squeeze=False,
                             layout="constrained")
    index = {int(v): i for i, v in enumerate(ids)}
    counts = {"accepted": 0, "rejected": 0, "false accept": 0}
    for ax, (i, j) in zip(axes.flat, views):
        if weights is not None and len(weights):
            lc = weights[weights["kind"].astype(str).str.startswith("loop")]
            segs = {"accepted": [], "rejected": [], "false accept": []}
            for r in lc.to_dict("records"):
                a, b = index.get(int(r["from_id"])), index.get(int(r["to_id"]))
                if a is None or b is None:
                    continue
                w = r["weight"]
                accepted = w is None or (isinstance(w, float) and math.isnan(w)) or w >= 0.5
                outlier = str(r["is_outlier"]).strip().lower() in ("1", "true")
                cls = ("false accept" if outlier else "accepted") if accepted else "rejected"
                segs[cls].append([(est[a, i], est[a, j]), (est[b, i], est[b, j])])
            from matplotlib.collections import LineCollection

            style = {"accepted": (ACCEPTED, 0.5, 0.5), "rejected": (REJECTED, 0.6, 0.45),
                     "false accept": (FALSE_ACCEPT, 1.6, 0.9)}
            for cls, s in segs.items():
                if s:
                    c, lw, al = style[cls]
                    ax.add_collection(LineCollection(s, colors=c, linewidths=lw, alpha=al,
                                                     zorder=1, label=f"{cls} ({len(s)})"))
                counts[cls] = len(s)
        if ref_xyz is not None:
            ax.plot(ref_xyz[:, i], ref_xyz[:, j], color=REFERENCE, lw=1.0, label="reference",
                    zorder=2)
        ax.plot(est[:, i], est[:, j], color=ESTIMATE, lw=1.0, label="estimate", zorder=3)
        ax.set_aspect("equal", adjustable="datalim")
        ax.autoscale_view()
        ax.set_xlabel("xyz"[i] + " (m)")
        ax.set_ylabel("xyz"[j] + " (m)")
        ax.legend(loc="best")
    size = FONT_SIZES["figure.titlesize"]
    fig.suptitle(textwrap.fill(title, int(width * 72 / (0.55 * size))))
    return save(fig, out_dir, stem, exts)

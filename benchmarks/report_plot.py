"""One matplotlib figure per knob, as PNG bytes: accuracy against time with the Pareto
front joined and highlighted and the dominated points greyed; a bar chart for a cost with
no accuracy axis."""

from __future__ import annotations

import io
import math

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.ticker import FuncFormatter
from report_model import Knob, front

FRONT = "#1f6fb4"
GREY = "#9a9a9a"


def _png(fig: plt.Figure) -> bytes:
    buf = io.BytesIO()
    fig.tight_layout()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    return buf.getvalue()


def _costs(knob: Knob) -> bytes:
    pts = [p for p in knob.points if math.isfinite(p.time)]
    fig, ax = plt.subplots(figsize=(7, 0.35 * len(pts) + 1.2))
    ax.barh([p.setting for p in pts], [p.time for p in pts],
            color=[GREY if p.noisy else FRONT for p in pts])
    ax.set_xscale("log")
    ax.set_xlabel(f"{knob.time_unit} (log; grey: noisy)")
    ax.invert_yaxis()
    ax.set_title(knob.name, fontsize=10)
    ax.grid(True, axis="x", alpha=0.3)
    return _png(fig)


def knob_png(knob: Knob) -> bytes | None:
    """The knob's figure, or None when it has nothing to plot."""
    if knob.cost_only:
        return _costs(knob) if knob.points else None
    pts = [p for p in knob.points if math.isfinite(p.time) and not math.isnan(p.accuracy)]
    if not pts:
        return None
    finite = [p.accuracy for p in pts if math.isfinite(p.accuracy)]
    lo, hi = (min(finite), max(finite)) if finite else (0.0, 1.0)
    pad = max(0.05 * (hi - lo), 0.5 if knob.higher_is_better else 1e-3 * max(abs(hi), 1e-9))
    # an exact reference (infinite PSNR) sits just above the finite points, marked as such
    top = hi + 3 * pad

    def y(a: float) -> float:
        return a if math.isfinite(a) else top

    fig, ax = plt.subplots(figsize=(7, 4.2))
    dom = [p for p in pts if p.dominated]
    ax.scatter([p.time for p in dom], [y(p.accuracy) for p in dom], c=GREY, s=28,
               label="never worth it (dominated)", zorder=2)
    fr = [p for p in front(knob) if p in pts]
    ax.plot([p.time for p in fr], [y(p.accuracy) for p in fr], "-o", c=FRONT, ms=7, lw=1.8,
            label="Pareto front", zorder=3)
    for p in pts:
        ax.annotate(p.setting + (" (exact)" if not math.isfinite(p.accuracy) else ""),
                    (p.time, y(p.accuracy)), fontsize=7, xytext=(4, 3),
                    textcoords="offset points", color=GREY if p.dominated else "black")
    times = [p.time for p in pts if p.time > 0]
    if times and max(times) / min(times) > 8:
        ax.set_xscale("log")
        ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    if not finite:
        ax.set_ylim(top - 1, top + 1)
    ax.set_xlabel(knob.time_unit + (" (log)" if ax.get_xscale() == "log" else ""))
    ax.set_ylabel(knob.accuracy_unit + ("" if knob.higher_is_better else " (lower is better)"))
    ax.set_title(knob.name, fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    return _png(fig)

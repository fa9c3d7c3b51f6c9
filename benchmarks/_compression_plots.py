"""The compression benchmark's plots: per test set, the rate-distortion curves (our modes,
the peers, the rate-controlled files at their targets) and what accuracy costs in time;
and every set's curves in one overview figure.

For ``--plot out/compression_rd.png`` the files are ``compression_rd.png`` (overview),
``compression_rd_<set>.png``, ``compression_speed.png`` (overview) and
``compression_speed_<set>.png``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from _compression_peers import PEERS, envelope

MARKS = {"paper": "o", "ordered": "s", "ycc": "v", "residual": "^", "predictive": "D",
         "warp": "P"}
PEER_STYLE = {"JPEG": (":", "tab:olive"), "WebP": ("-.", "tab:cyan"),
              "JPEG2000": ("--", "tab:gray"), "x265": ("-", "k")}


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _sets(result: dict[str, Any], key: str) -> list[str]:
    order = [s["name"] for s in result.get("sets", [])]
    present = {r["dataset"] for r in result.get(key, [])}
    return [n for n in order if n in present] + sorted(present - set(order))


def _grid(n: int, w: float, h: float) -> tuple[Any, Any]:
    cols = min(3, n)
    rows = math.ceil(n / cols)
    return _plt().subplots(rows, cols, figsize=(w * cols, h * rows), squeeze=False)


def _rd_axis(ax: Any, result: dict[str, Any], ds: str, legend: bool) -> None:
    rows = [r for r in result["rows"] if r["dataset"] == ds]
    for peer in PEERS:
        pts = sorted((r["ratio"], r["psnr_db"]) for r in rows if r.get("peer") == peer)
        if pts:
            ls, colour = PEER_STYLE[peer]
            ax.plot(*zip(*pts, strict=True), ls, color=colour, lw=1.2, marker=".", ms=4,
                    label=peer + (" (no random access)" if peer == "x265" else " (per view)"))
    for i, (mode, marker) in enumerate(MARKS.items()):
        pts = [(r["ratio"], r["psnr_db"]) for r in rows if r.get("mode") == mode]
        if not pts:
            continue
        env = envelope(pts)
        ax.plot(*zip(*pts, strict=True), marker, ms=6, color=f"C{i}", alpha=0.85,
                label=f"lightslab {mode}")
        if len(env) > 1:
            ax.plot(*zip(*env, strict=True), "-", lw=0.8, color=f"C{i}", alpha=0.6)
    rc = [r for r in result.get("rate_control", []) if r["dataset"] == ds and "ratio" in r]
    for r in rc:
        ax.plot(r["ratio"], r["psnr_db"], "*", ms=13, color="crimson", mec="k", mew=0.5)
        ax.annotate(f"asked {r['target_ratio']:g}:1", (r["ratio"], r["psnr_db"]), fontsize=7,
                    xytext=(4, -10), textcoords="offset points")
    if rc:
        ax.plot([], [], "*", ms=11, color="crimson", mec="k", mew=0.5,
                label="rate control (compress_to_target)")
    for R in result.get("targets", []):
        ax.axvline(R, color="crimson", ls=":", lw=0.7, alpha=0.6)
    if ds.startswith("lego"):  # the quality lines, stated on Lego Knights
        ax.plot([100, 40], [31, 35], "k_", ms=16, mew=2, label="quality lines (31 dB, 35 dB)")
    desc = next((s["description"] for s in result.get("sets", []) if s["name"] == ds), "")
    _style(ax, "compression ratio (raw RGB bytes / file bytes)", "PSNR (dB)",
           f"{ds}: {desc}" if desc else ds, legend)


def plot_rd(result: dict[str, Any], path: Path) -> list[Path]:
    """PSNR against ratio: one figure per set beside ``path``, and all sets in ``path``."""
    plt = _plt()
    names = _sets(result, "rows")
    written = []
    for ds in names:
        fig, ax = plt.subplots(figsize=(10, 6))
        _rd_axis(ax, result, ds, legend=True)
        out = path.with_name(f"{path.stem}_{ds}{path.suffix}")
        _save(fig, out)
        written.append(out)
    if names:
        fig, axes = _grid(len(names), 6.5, 4.8)
        for ax, ds in zip(axes.flat, names, strict=False):
            _rd_axis(ax, result, ds, legend=ds == names[0])
        for ax in list(axes.flat)[len(names):]:
            ax.set_visible(False)
        _save(fig, path)
        written.append(path)
    return written


def _speed_axes(axes: Any, result: dict[str, Any], ds: str, legend: bool) -> None:
    sp = [x for x in result["speed"] if x["dataset"] == ds]
    for col, key, xlabel in (
            (0, "render_vs_raw", "uvst render time / raw render time (same run)"),
            (1, "fetch_many_msps", "random access, M samples/s (fetch_many, checked)")):
        ax = axes[col]
        for i, (mode, m) in enumerate(MARKS.items()):
            pts = [x for x in sp if x["mode"] == mode]
            for x in pts:
                ax.plot(x[key], x["psnr_db"], m, ms=7, color=f"C{i}",
                        mec="crimson" if x["file"].startswith("target") else None)
                ax.annotate(f"{x['ratio']:.0f}:1", (x[key], x["psnr_db"]), fontsize=6,
                            xytext=(3, 3), textcoords="offset points")
                if col == 1 and x.get("gather_ceiling_msps"):  # this file's gather ceiling
                    c = x["gather_ceiling_msps"]
                    ax.plot([x[key], c], [x["psnr_db"]] * 2, ":", lw=0.8, color=f"C{i}")
                    ax.plot(c, x["psnr_db"], "|", ms=8, color=f"C{i}")
            if pts:
                ax.plot([], [], m, color=f"C{i}", label=mode)
        if col == 0:
            ax.axvline(1.5, color="k", ls="--", lw=1, label="render line: at most 1.5x raw")
        else:
            ax.axvline(200.0, color="k", ls="--", lw=1, label="paper's layouts: 200 M/s")
            ax.plot([], [], "|:", color="grey", label="ceiling: bare random loads, same data")
        if any(x["file"].startswith("target") for x in sp):
            ax.plot([], [], "o", mfc="none", mec="crimson", label="rate-controlled file")
        _style(ax, xlabel, "PSNR (dB); labels: ratio", f"{ds}", legend, log=col == 1)


def plot_speed(result: dict[str, Any], path: Path) -> list[Path]:
    """PSNR against render time (x raw) and random-access throughput, per set and in one
    overview (``<stem without _rd>_speed[_<set>].png``)."""
    plt = _plt()
    names = _sets(result, "speed")
    stem = path.stem.replace("_rd", "") + "_speed"
    written = []
    for ds in names:
        fig, axes = plt.subplots(1, 2, figsize=(13, 5.5), squeeze=False)
        _speed_axes(axes[0], result, ds, legend=True)
        out = path.with_name(f"{stem}_{ds}{path.suffix}")
        _save(fig, out)
        written.append(out)
    if names:
        fig, axes = plt.subplots(len(names), 2, figsize=(13, 4.5 * len(names)), squeeze=False)
        for j, ds in enumerate(names):
            _speed_axes(axes[j], result, ds, legend=j == 0)
        out = path.with_name(f"{stem}{path.suffix}")
        _save(fig, out)
        written.append(out)
    return written


def _minor_label(v: float) -> str:
    """Minor ticks of a log axis labelled at 2, 3 and 5 times a power of ten only (the
    others crowd)."""
    lead = f"{v:.0e}"[0]
    return f"{v:g}" if lead in "235" else ""


def _style(ax: Any, xlabel: str, ylabel: str, title: str, legend: bool,
           log: bool = True) -> None:
    from matplotlib.ticker import FuncFormatter

    if log:
        ax.set_xscale("log")
        ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))  # 40, not 4 x 10^1
        ax.xaxis.set_minor_formatter(FuncFormatter(lambda v, _: _minor_label(v)))
        ax.tick_params(axis="x", which="minor", labelsize=7)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    if legend:
        ax.legend(fontsize=7, loc="best")


def _save(fig: Any, path: Path) -> None:
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    _plt().close(fig)

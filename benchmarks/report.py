"""The accuracy-against-time report: every benchmark's measured rows, knob by knob, each
with a table of time against error and a plot with its Pareto front marked.

Reads the JSON files the benchmarks wrote into ``--dir`` (render, viewer, compression,
compression_views, calibration, report_compression, report_scan, sim, drivers, scan) and
``report_runs.json`` (how each benchmark ran: written by ``lightslab report``), and writes
there ``report.md`` (plots as ``plots/*.png``), a self-contained ``report.html`` (plots
embedded) and ``report.png`` (the summary plot). Missing files are listed, never invented.
Nothing here measures: it only collates measurements.

    .venv/bin/python benchmarks/report.py --dir out/bench

``lightslab report --out DIR [--quick]`` runs the benchmarks and then this.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import os
import re
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from report_html import write_html, write_md
from report_knobs import MAKERS
from report_model import Knob, machine
from report_plot import knob_png


def _load(d: Path, name: str) -> dict[str, Any] | None:
    p = d / f"{name}.json"
    return json.loads(p.read_text()) if p.is_file() else None


def collect(d: Path) -> tuple[list[Knob], list[str]]:
    """Every knob the JSON in ``d`` holds, and what is missing or unreadable."""
    data = {name: _load(d, name) for name in MAKERS}
    present = {k: v for k, v in data.items() if v is not None}
    knobs: list[Knob] = []
    missing = []
    for name, make in MAKERS.items():
        if name not in present:
            missing.append(name)
            continue
        try:
            knobs += make(present[name], present)
        except (KeyError, TypeError, ValueError, ZeroDivisionError) as exc:
            missing.append(f"{name} (unreadable: {type(exc).__name__}: {exc})")
    return knobs, missing


def _slug(name: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", name.lower()).strip("-")


def summary_png(knobs: list[Knob], path: Path) -> None:
    """Every knob's time relative to its fastest setting against its PSNR, front in colour
    (the knobs that measure PSNR), so one picture shows what accuracy costs everywhere."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 5))
    for i, k in enumerate(k for k in knobs if "PSNR" in k.accuracy_unit):
        pts = [p for p in k.points if math.isfinite(p.time) and math.isfinite(p.accuracy)
               and p.time > 0]
        if not pts:
            continue
        t0 = min(p.time for p in pts)
        fr = sorted((p for p in pts if not p.dominated), key=lambda p: p.time)
        ax.plot([p.time / t0 for p in fr], [p.accuracy for p in fr], "-o", ms=4,
                color=f"C{i % 10}", label=k.name)
        dom = [p for p in pts if p.dominated]
        ax.scatter([p.time / t0 for p in dom], [p.accuracy for p in dom], s=10,
                   color=f"C{i % 10}", alpha=0.3)
    ax.set_xscale("log")
    ax.set_xlabel("time / the knob's fastest setting (log)")
    ax.set_ylabel("PSNR (dB)")
    ax.set_title("What accuracy costs in time: Pareto fronts (faint: never worth it)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=6, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def report(d: Path, meta: dict[str, Any] | None = None) -> tuple[Path, Path]:
    """Collate ``d``'s JSON into ``d/report.md`` and ``d/report.html``."""
    knobs, missing = collect(d)
    runs = _load(d, "report_runs") or {}
    # the runs record what differs from now (the load when they started)
    meta = {"machine": {**machine(), **(runs.get("machine") or {})},
            "date": runs.get("date") or dt.date.today().isoformat(),
            "command": runs.get("command") or f"python benchmarks/report.py --dir {d}",
            "wall_s": runs.get("wall_s"), "steps": runs.get("steps", []), **(meta or {})}
    failed = {s["name"] for s in meta["steps"] if s["rc"] != 0}
    ran = {s["name"] for s in meta["steps"]}
    if meta["steps"]:  # JSON that this run did not write: say where it comes from
        for name in MAKERS:
            p = d / f"{name}.json"
            if name not in ran and p.is_file():
                when = dt.datetime.fromtimestamp(p.stat().st_mtime).strftime("%Y-%m-%d %H:%M")
                meta.setdefault("earlier", []).append(f"{name}.json (written {when})")
    missing = [m + (" (not run under --quick)" if runs.get("quick") and m not in ran else "")
               for m in missing if m.split(" ")[0] not in failed] + [
        f"{n} (failed, see Runs)" for n in sorted(failed)]
    (d / "plots").mkdir(exist_ok=True)
    pngs: dict[str, bytes] = {}
    plots: dict[str, str] = {}
    for k in knobs:
        png = knob_png(k)
        if png is not None:
            pngs[k.name] = png
            rel = f"plots/{_slug(k.name)}.png"
            (d / rel).write_bytes(png)
            plots[k.name] = rel
    summary_png(knobs, d / "report.png")
    md, page = d / "report.md", d / "report.html"
    # each through a temporary name: an interrupted collation leaves no half-written page
    for path, text in ((md, write_md(knobs, plots, meta, missing)),
                       (page, write_html(knobs, pngs, meta, missing))):
        tmp = path.with_name(f".{path.name}.partial-{os.getpid()}")
        tmp.write_text(text)
        os.replace(tmp, path)
    return md, page


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--dir", type=Path, default=Path("out/bench"))
    args = ap.parse_args()
    md, page = report(args.dir)
    text = md.read_text()
    print(f"wrote {md}, {page} and {args.dir / 'report.png'}\n")
    # the summary table is what a reader wants on the terminal: printed last
    start = text.find("## Summary")
    end = text.find("\n## ", start + 1)
    print(text[start:end if end > 0 else None].rstrip())


if __name__ == "__main__":
    main()

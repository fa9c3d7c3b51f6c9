"""The accuracy-versus-time report: every benchmark's measured rows in one table and plot.

Reads the JSON files the benchmarks wrote (render, sim, calibration, compression,
drivers) from ``--dir`` and writes ``report.md`` and ``report.png`` there. Missing files
are listed, never invented. Nothing here measures: it only collates measurements.

    .venv/bin/python benchmarks/report.py --dir out/bench
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

Row = dict[str, Any]


def _load(d: Path, name: str) -> dict[str, Any] | None:
    p = d / f"{name}.json"
    return json.loads(p.read_text()) if p.is_file() else None


def render_rows(r: dict[str, Any]) -> list[Row]:
    return [
        {
            "area": "viewer",
            "what": f"render 512x512 {m}",
            "ms": v["ms_per_frame"],
            "accuracy": v["psnr_db"],
            "unit": "dB vs exact rays",
            "baseline_ms": v["baseline_ms_per_frame"],
        }
        for m, v in r["modes"].items()
    ]


def sim_rows(r: dict[str, Any]) -> list[Row]:
    rows = [
        {"area": "simulation", "what": f"frame {k} px", "ms": v, "accuracy": None, "unit": ""}
        for k, v in r["frame_ms"].items()
    ]
    rows += [
        {"area": "simulation", "what": f"effect {k}", "ms": v, "accuracy": None, "unit": ""}
        for k, v in r["effects_ms"].items()
    ]
    return rows


def calibration_rows(r: dict[str, Any]) -> list[Row]:
    rows: list[Row] = []
    for case, c in r.get("filters", {}).get("cases", {}).items():
        for f, v in c.get("filters", {}).items():
            rows.append(
                {
                    "area": "keystone",
                    "what": f"{f} ({case})",
                    "ms": v.get("ms_fast"),
                    "accuracy": v.get("psnr_fast_db"),
                    "unit": "dB vs exact",
                }
            )
    for n, p in r.get("poses", {}).items():
        rows.append(
            {
                "area": "intrinsics",
                "what": f"{n} board poses",
                "ms": 1e3 * p["solve_s"],
                "accuracy": p["true_error_px_rms"],
                "unit": "px RMS projection error",
            }
        )
    for name, m in r.get("models", {}).items():
        rows.append(
            {
                "area": "intrinsics",
                "what": f"lens model {name}",
                "ms": 1e3 * m["solve_s"],
                "accuracy": m["true_error_px_rms"],
                "unit": "px RMS projection error",
            }
        )
    return rows


def compression_rows(r: dict[str, Any]) -> list[Row]:
    rows: list[Row] = []
    for x in r.get("rows", []):
        t = x.get("encode_s")
        rows.append(
            {
                "area": f"compression {x['dataset']}",
                "what": f"{x['codec']} {x['ratio']:.0f}:1",
                "ms": None if t is None else 1e3 * t,
                "accuracy": x["psnr_db"],
                "unit": "dB (encode ms)",
            }
        )
    for s in r.get("speed", []):
        rows.append(
            {
                "area": f"compression {s['dataset']}",
                "what": f"render from .lfz ({s['file']})",
                "ms": s.get("render_ms"),
                "accuracy": None,
                "unit": f"x{s.get('render_vs_raw', math.nan):.2f} raw",
            }
        )
    return rows


def drivers_rows(r: dict[str, Any]) -> list[Row]:
    return [
        {
            "area": "drivers",
            "what": x["protocol"],
            "ms": x["ms"],
            "accuracy": None,
            "unit": f"x{x['ratio']:.1f} loopback",
        }
        for x in r.get("latency", [])
    ]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--dir", type=Path, default=Path("out/bench"))
    args = ap.parse_args()
    makers = {
        "render": render_rows,
        "sim": sim_rows,
        "calibration": calibration_rows,
        "compression": compression_rows,
        "drivers": drivers_rows,
    }
    rows: list[Row] = []
    missing = []
    for name, make in makers.items():
        data = _load(args.dir, name)
        if data is None:
            missing.append(name)
            continue
        try:
            rows += make(data)
        except (KeyError, TypeError) as exc:
            missing.append(f"{name} (unreadable: {exc})")

    def fmt(x: Any, spec: str) -> str:
        return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, spec)

    lines = [
        "# Accuracy against time (measured)",
        "",
        "| area | what | ms | accuracy | unit |",
        "|---|---|---:|---:|---|",
    ]
    lines += [
        f"| {r['area']} | {r['what']} | {fmt(r['ms'], '.2f')} | {fmt(r['accuracy'], '.2f')} | {r['unit']} |"
        for r in rows
    ]
    if missing:
        lines += ["", "Not measured in this run: " + ", ".join(missing)]
    (args.dir / "report.md").write_text("\n".join(lines) + "\n")

    pts = [r for r in rows if r["ms"] and r["accuracy"] is not None and r["unit"].startswith("dB")]
    fig, ax = plt.subplots(figsize=(8, 5))
    for area in sorted({r["area"] for r in pts}):
        sel = [r for r in pts if r["area"] == area]
        ax.scatter([r["ms"] for r in sel], [r["accuracy"] for r in sel], label=area)
    ax.set_xscale("log")
    ax.set_xlabel("time (ms, log)")
    ax.set_ylabel("PSNR (dB)")
    ax.set_title("Accuracy against time, every measured row")
    ax.grid(True, alpha=0.3)
    if pts:
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(args.dir / "report.png", dpi=110)
    print("\n".join(lines))
    print(f"\nwrote {args.dir / 'report.md'} and {args.dir / 'report.png'}")


if __name__ == "__main__":
    main()

"""Compression knobs for the accuracy-against-time report, one at a time from one base
setting: codebook size, tile shape, training fraction, entropy coder, and predictive
against plain VQ.

Data: Lego Knights cropped to its middle N x N views (``--views``, default 16, quick 8), the same
crop as ``benchmarks/compression.py``. Per setting: PSNR over every RGB sample against the
data compressed, compression ratio (raw RGB bytes / file bytes), training and encoding
time (one run: training is the slow part and is deterministic in its seed), and decoding
time: reading the ``.lfz`` (entropy decode) plus the full dequantisation, median of
``--decode-runs`` with its spread. Baseline in the same run: the base setting
(ordered 2x2x2x2, k=1024, 5 % training tiles, zstd); each time is also given as a ratio to
it. Render: uvst 512 x 512 from the file against raw samples, interleaved, best of 12
(quick 5) each: what the ``.lfz`` layout costs the viewer.

    .venv/bin/python benchmarks/report_compression.py [--json PATH] [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
import compression as bench
from rich.console import Console
from rich.table import Table

from lightslab.compression import (
    CompressionSettings,
    compress_lightfield,
    load_lfz,
    mse,
    psnr_from_mse,
)
from lightslab.lightfield import RawSource

BASE = CompressionSettings(mode="ordered", codebook=1024, tile=(2, 2, 2, 2),
                           train_fraction=0.05, entropy="zstd")


def knobs(quick: bool) -> dict[str, list[tuple[str, CompressionSettings]]]:
    """Each knob's settings, the base among them (measured once, shared)."""
    b = BASE
    pred = b.with_(mode="predictive", codebook=256, ref_spacing=4, ref_quality=90,
                   pred_block=4, pred_block_uv=4)
    tiles = [(1, 1, 2, 2), (2, 2, 2, 2), (1, 1, 4, 4)]
    if not quick:
        tiles += [(2, 2, 1, 1), (4, 4, 2, 2)]
    out: dict[str, list[tuple[str, CompressionSettings]]] = {
        "compression codebook": [(f"k={k}", b.with_(codebook=k))
                                 for k in ((256, 1024, 4096) if quick
                                           else (64, 256, 1024, 4096, 16384))],
        "compression tile shape": [(f"tile {'x'.join(map(str, t))}", b.with_(tile=t))
                                   for t in tiles],
        "compression training fraction": [(f"train {f:g}", b.with_(train_fraction=f))
                                          for f in ((0.01, 0.05, 0.2) if quick
                                                    else (0.01, 0.02, 0.05, 0.2, 0.5))],
        "compression entropy coder": [(e, b.with_(entropy=e))
                                      for e in ("zstd", "gzip", "xz", "ppmd")],
        "compression predictive vs plain VQ": [
            ("paper k=1024", b.with_(mode="paper")),
            ("ordered k=1024", b),
            ("predictive k=256 R4 q90", pred),
            ("warp R4 q90 (prediction only)", pred.with_(mode="warp", codebook=1)),
        ],
    }
    if not quick:
        out["compression predictive vs plain VQ"].append(
            ("predictive k=1024 R4 q90 ppmd", pred.with_(codebook=1024, entropy="ppmd")))
    return out


def measure(lf: Any, s: CompressionSettings, path: Path, decode_runs: int,
            render: tuple[Any, Any, int]) -> dict[str, Any]:
    """One setting: compress, decode ``decode_runs`` times, PSNR, and the uvst render time
    from the file against raw samples (``render``: raw source, camera, rounds)."""
    res = compress_lightfield(lf, path, s, measure=False)
    raw, cam, rounds = render
    ms, raw_ms = bench.render_pair_ms(load_lfz(path), raw, cam, rounds=rounds)
    dec = []
    for _ in range(decode_runs):
        t0 = time.perf_counter()
        src = load_lfz(path)
        for k in range(len(src.slabs)):
            src.decode_slab_packed(k)
        dec.append(time.perf_counter() - t0)
    m = mse(lf, load_lfz(path))
    med = statistics.median(dec)
    return {"settings": s.to_dict(), "codec": bench.label(s), "psnr_db": psnr_from_mse(m),
            "ratio": res.ratio, "bytes": res.file_bytes,
            "train_s": res.times_s["train"] + res.times_s.get("predict", 0.0),
            "encode_s": res.times_s["encode"], "write_s": res.times_s["write"],
            "decode_s": med, "decode_runs": decode_runs,
            "render_ms": ms, "raw_render_ms": raw_ms, "render_vs_raw": ms / raw_ms,
            "render_rounds": rounds,
            "decode_spread": (max(dec) - min(dec)) / med if decode_runs > 1 else None}


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--json", type=Path, help="write the results here")
    ap.add_argument("--quick", action="store_true", help="8 x 8 views, fewer settings")
    ap.add_argument("--views", type=int, help="N x N views of Lego Knights (default 16)")
    ap.add_argument("--decode-runs", type=int, default=3)
    args = ap.parse_args(argv)
    console = Console(width=150)
    n = args.views or (8 if args.quick else 16)
    lf = bench.lego_knights(n)
    render = (RawSource.from_lightfield(lf), bench.bench_camera(lf), 5 if args.quick else 12)
    done: dict[str, dict[str, Any]] = {}
    out: dict[str, list[dict[str, Any]]] = {}
    t_start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        for knob, settings in knobs(args.quick).items():
            out[knob] = []
            for name, s in settings:
                key = json.dumps(s.to_dict(), sort_keys=True, default=str)
                if key not in done:
                    done[key] = measure(lf, s, Path(tmp) / f"{len(done)}.lfz",
                                        args.decode_runs, render)
                    r = done[key]
                    console.print(f"  {knob} / {name}: {r['psnr_db']:.2f} dB, "
                                  f"{r['ratio']:.1f}:1, train {r['train_s']:.2f} s, encode "
                                  f"{r['encode_s']:.2f} s, decode {r['decode_s']:.3f} s")
                out[knob].append({"setting": name, **done[key]})
    base = done[json.dumps(BASE.to_dict(), sort_keys=True, default=str)]
    for rows in out.values():
        for r in rows:
            for k in ("train_s", "encode_s", "decode_s"):
                r[k.replace("_s", "_vs_base")] = r[k] / base[k] if base[k] > 0 else None
    result = {"data": f"Lego Knights {n}x{n}x256x256", "knobs": out, "base": bench.label(BASE),
              "wall_s": time.perf_counter() - t_start, "cpus": os.cpu_count()}
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1, default=float))
    for knob, rows in out.items():
        t = Table(title=f"{knob}, {result['data']} (x base = time / {result['base']}, "
                        "same run)")
        for col in ("setting", "PSNR dB", "ratio", "train s", "encode s", "x base",
                    "decode s", "x base"):
            t.add_column(col, justify="left" if col == "setting" else "right")
        for r in rows:
            t.add_row(r["setting"], f"{r['psnr_db']:.2f}", f"{r['ratio']:.1f}",
                      f"{r['train_s']:.2f}", f"{r['encode_s']:.2f}",
                      f"{(r['train_s'] + r['encode_s']) / (base['train_s'] + base['encode_s']):.2f}",
                      f"{r['decode_s']:.3f}", f"{r['decode_vs_base']:.2f}")
        console.print(t)
    return result


if __name__ == "__main__":
    main()

"""Random access alone: ``fetch_many`` on every fetch layout the usual settings produce,
against the bare-gather ceilings of each file's working set, in a few minutes.

    .venv/bin/python benchmarks/random_access.py [--sets lego17,dragon] [--rounds 11]
        [--samples 8000000] [--json out.json]

``benchmarks/compression.py`` measures the same speeds for every file it writes (hours on
every set); this script compresses one file per layout on each set (the paper's 2x2x2x2
and 1x1x2x2 tiles, ordered 4x4x2x2, residual, predictive, warp) and measures only random
access, so the line can be checked in one sitting.

Per file: ``fetch_many`` on ``--samples`` uniform random ``(k, iv, iu, row, col)``
(drawn beforehand, not timed), bounds-checked and ``check=False``, into one ``out=``
array; the working set (the arrays a fetch reads); and two ceilings over that many bytes,
one random uint64 load per sample from a precomputed index stream: ``plain`` (one loop:
the bare gather the issue's line is stated against) and ``prefetched`` (each chunk's
addresses prefetched first, as the fetch loops do: the stricter ceiling); and the bare
fetch, ``bare``: the least any ``fetch_many`` does, reading the same ``(N, 5)`` int64
coordinates, the same bounds test, a raw array's address and one prefetched load over
the same bytes, writing the same uint32 per sample. Where half the plain gather lies above
the bare fetch (files that sit in cache, where the gather streams only an 8-byte index per
sample and the fetch's own 40 bytes of input are what it waits on), the half-gather line
is out of reach for every layout on this machine, and the table says so (``n/r``). All
are interleaved, best of ``--rounds`` rounds, so the machine's load weighs on them alike.
The line: at least 200 M samples/s for the paper's layouts, at least half the plain
ceiling for the others. The table is printed last.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _compression_data import SETS  # noqa: E402
from _compression_speed import (  # noqa: E402
    CEILING_LINE,
    PAPER_LAYOUTS,
    PAPER_LINE_MSPS,
    bare_fetch_fn,
    fetch_speeds,
    random_queries,
    working_set_bytes,
)

from lightslab.compression import (  # noqa: E402
    CompressionSettings,
    compress_lightfield,
    load_lfz,
    settings_label,
)

BASE = CompressionSettings()
SETTINGS = (
    BASE.with_(mode="ordered", codebook=1024),
    BASE.with_(mode="ordered", codebook=1024, tile=(1, 1, 2, 2)),
    BASE.with_(mode="ordered", codebook=4096, tile=(4, 4, 2, 2)),
    BASE.with_(mode="residual", codebook=1024, codebook2=64),
    BASE.with_(mode="predictive", codebook=256, ref_spacing=4),
    BASE.with_(mode="warp", codebook=1, ref_spacing=8, ref_quality=95),
)


def measure(src: Any, q: np.ndarray, rounds: int) -> dict[str, float]:
    bare = bare_fetch_fn(q, np.array([s.shape for s in src.slabs]), working_set_bytes(src))
    return fetch_speeds(src, q, rounds, {"bare": bare})


def main(argv: list[str] | None = None) -> list[dict[str, Any]]:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--sets", default="lego17,dragon", help=f"comma list of {', '.join(SETS)}")
    ap.add_argument("--rounds", type=int, default=11, help="interleaved rounds (best of)")
    ap.add_argument("--samples", type=int, default=8_000_000, help="samples per fetch")
    ap.add_argument("--json", type=Path, help="write the rows here")
    args = ap.parse_args(argv)
    rows: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        for name in [n.strip() for n in args.sets.split(",") if n.strip()]:
            if name not in SETS:
                raise SystemExit(f"--sets: unknown {name}; choose from {', '.join(SETS)}")
            lf = SETS[name].load()
            q = random_queries(lf, args.samples)
            for i, s in enumerate(SETTINGS):
                path = Path(tmp) / f"{name}{i}.lfz"
                res = compress_lightfield(lf, path, s)
                src = load_lfz(path)
                m = measure(src, q, args.rounds)
                best = max(m["checked"], m["unchecked"])
                layout = src.fetch_layout
                paper = layout in PAPER_LAYOUTS
                row = {"set": name, "settings": settings_label(s), "layout": layout,
                       "ratio": res.ratio, "psnr_db": res.psnr_db,
                       "working_set_mb": working_set_bytes(src) / 1e6, **m,
                       "vs_plain": best / m["plain"], "vs_prefetched": best / m["prefetched"],
                       "vs_bare": best / m["bare"], "bare_vs_plain": m["bare"] / m["plain"],
                       "reachable": paper or CEILING_LINE * m["plain"] <= m["bare"],
                       "line": f">= {PAPER_LINE_MSPS:g} M/s" if paper
                       else f">= {CEILING_LINE:g} x plain",
                       "line_met": best >= PAPER_LINE_MSPS if paper
                       else best >= CEILING_LINE * m["plain"]}
                rows.append(row)
                print(f"  {name} {layout}: {best:.0f} M/s, {row['vs_plain']:.2f}x plain, "
                      f"{row['vs_prefetched']:.2f}x prefetched", file=sys.stderr, flush=True)
                path.unlink()
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(rows, indent=1))
    print_table(rows, time.perf_counter() - t0, args)
    return rows


def _met(r: dict[str, Any]) -> str:
    return "yes" if r["line_met"] else ("NO" if r["reachable"] else "n/r")


def print_table(rows: list[dict[str, Any]], total_s: float, args: argparse.Namespace) -> None:
    print(f"\nRandom access (fetch_many, {args.samples / 1e6:g} M uniform random samples, all "
          f"cores, out= reused; M samples/s, best of {args.rounds} interleaved rounds); MB = "
          "the arrays a fetch reads; plain / pf = one bare random uint64 load per sample over "
          "that many bytes, in one loop / with each chunk prefetched first; bare = the least a "
          "fetch_many does (the same coordinates and bounds test, one load); met: 'n/r' where "
          "0.5 x plain exceeds bare: out of reach for any layout")
    head = (f"{'set':8s} {'layout':16s} {'ratio':>7s} {'MB':>6s} {'checked':>8s} "
            f"{'unchkd':>7s} {'plain':>6s} {'pf':>6s} {'bare':>6s} {'x plain':>7s} "
            f"{'x pf':>5s} {'x bare':>6s} {'b/plain':>7s} {'line':>16s} {'met':>4s}")
    print(head)
    print("-" * len(head))
    for r in rows:
        print(f"{r['set']:8s} {r['layout']:16s} {r['ratio']:6.1f}: {r['working_set_mb']:6.1f} "
              f"{r['checked']:8.0f} {r['unchecked']:7.0f} {r['plain']:6.0f} "
              f"{r['prefetched']:6.0f} {r['bare']:6.0f} {r['vs_plain']:7.2f} "
              f"{r['vs_prefetched']:5.2f} {r['vs_bare']:6.2f} {r['bare_vs_plain']:7.2f} "
              f"{r['line']:>16s} {_met(r):>4s}")
    out_of_reach = sum(not r["line_met"] and not r["reachable"] for r in rows)
    print(f"{sum(r['line_met'] for r in rows)} of {len(rows)} files meet the line, "
          f"{out_of_reach} more where it is out of reach (n/r); total {total_s:.0f} s")


if __name__ == "__main__":
    main()

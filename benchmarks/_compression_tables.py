"""The compression benchmark's tables, printed last: speeds of every file, the
rate-distortion rows, each mode's gap to x265, and (the last table) rate control per set
and target beside the best mode's gap to x265."""

from __future__ import annotations

import math
import re
from typing import Any

from _compression_speed import CEILING_LINE, PAPER_LINE_MSPS


def _f(x: Any, fmt: str) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        width = re.match(r"[+]?(\d*)", fmt)
        return "-".rjust(int(width.group(1)) if width and width.group(1) else 1)
    return format(x, fmt)


def speed_table(result: dict[str, Any]) -> None:
    print("\nSpeed (same run, every file). fetch_many = random access through the batch API on "
          "all cores into one out= array, M samples/s, bounds-checked and check=False; raw np "
          "= numpy fancy indexing of the raw arrays; MB = the arrays a fetch reads; ceiling = "
          "one bare random uint64 load per sample over that many bytes, in a plain loop (pf: "
          "prefetching each chunk's addresses first, the stricter ceiling; both interleaved "
          "with fetch_many, best of 9 rounds); x ceil = the better "
          f"fetch_many / ceiling; line: paper's layouts >= {PAPER_LINE_MSPS:g} M/s, others >= "
          f"{CEILING_LINE:g} x ceiling; loop1/loop2 = the renderer's inlined fetch on 1 and 2 "
          "threads (raw2: raw samples, same loop); render = uvst 512x512 against raw")
    print(f"{'set':9} {'file':44} {'layout':14} {'PSNR':>6} {'ratio':>6} {'fetch_many':>10} "
          f"{'unchecked':>9} {'raw np':>6} {'MB':>6} {'ceiling':>7} {'x ceil':>6} {'pf':>6} "
          f"{'x pf':>5} "
          f"{'line':>5} {'loop1':>6} {'loop2':>6} {'raw2':>5} {'render':>6} {'raw':>5} "
          f"{'x raw':>5}")
    for s in result["speed"]:
        line = "met" if s.get("random_access_line_met") else "NOT"
        print(f"{s['dataset']:9} {s['file'][:44]:44} {s.get('layout', '?')[:14]:14} "
              f"{_f(s.get('psnr_db'), '6.2f')} {_f(s.get('ratio'), '6.1f')} "
              f"{_f(s.get('fetch_many_msps'), '10.0f')} "
              f"{_f(s.get('fetch_many_unchecked_msps'), '9.0f')} "
              f"{_f(s.get('raw_fancy_index_msps'), '6.0f')} {_f(s.get('working_set_mb'), '6.1f')} "
              f"{_f(s.get('gather_ceiling_msps'), '7.0f')} "
              f"{_f(s.get('fetch_many_vs_ceiling'), '6.2f')} "
              f"{_f(s.get('gather_prefetched_msps'), '6.0f')} "
              f"{_f(s.get('fetch_many_vs_prefetched'), '5.2f')} {line:>5} "
              f"{s['random_access_msps']:6.0f} {s['random_access_msps_mt']:6.0f} "
              f"{s['raw_random_access_msps_mt']:5.0f} {_f(s['render_ms'], '6.1f')} "
              f"{_f(s['raw_render_ms'], '5.1f')} {_f(s['render_vs_raw'], '5.2f')}"
              f"{'' if s['render_vs_raw'] <= 1.5 else '  render>1.5x'}")


def rd_table(result: dict[str, Any]) -> None:
    print("\nRate-distortion (PSNR over all RGB samples; peers interpolated at the same ratio; "
          "train/enc/load in s)")
    print(f"{'set':9} {'codec':44} {'ratio':>7} {'bpp':>6} {'PSNR':>6} {'JPEG':>6} "
          f"{'WebP':>6} {'J2K':>6} {'x265':>6} {'pred':>5} {'train':>6} {'enc':>6} "
          f"{'load':>5}")
    for r in result["rows"]:
        print(f"{r['dataset']:9} {r['codec'][:44]:44} {r['ratio']:7.1f} {r['bpp']:6.3f} "
              f"{r['psnr_db']:6.2f} {_f(r.get('JPEG_db_at_ratio'), '6.2f')} "
              f"{_f(r.get('WebP_db_at_ratio'), '6.2f')} {_f(r.get('JPEG2000_db_at_ratio'), '6.2f')} "
              f"{_f(r.get('x265_db_at_ratio'), '6.2f')} {_f(r.get('predict_s'), '5.1f')} "
              f"{_f(r.get('train_s'), '6.1f')} {_f(r.get('encode_s'), '6.1f')} "
              f"{_f(r.get('load_s'), '5.2f')}")


def gap_table(result: dict[str, Any]) -> None:
    ratios = sorted({float(k.rsplit("_", 1)[1]) for g in result["gaps"] for k in g
                     if k.startswith("gap_db_at_")})
    print("\nGap to x265 (dB; each mode's upper envelope minus x265's, both interpolated in log "
          "ratio, a file counting at every ratio below its own down to the smallest measured; "
          "'-' where a curve does not reach that ratio; best = all our modes together)")
    head = " ".join(f"{f'PSNR@{r:g}':>9} {f'gap@{r:g}':>8}" for r in ratios)
    print(f"{'set':9} {'mode':11} {'files':>5} {'ratios':>13} {head}")
    for g in result["gaps"]:
        lo, hi = g["ratio_range"]
        cells = " ".join(f"{_f(g.get(f'psnr_db_at_{r:g}'), '9.2f')} "
                         f"{_f(g.get(f'gap_db_at_{r:g}'), '+8.2f')}" for r in ratios)
        print(f"{g['dataset']:9} {g['mode']:11} {g['files']:5d} {f'{lo:.0f}-{hi:.0f}:1':>13} "
              f"{cells}")


def rate_control_table(result: dict[str, Any]) -> None:
    rc = result.get("rate_control", [])
    budget = result.get("budget_s")
    print("\nRate control (compress_to_target(ratio=R), budget "
          f"{'the library default' if budget is None else f'{budget:g} s'} per target; "
          "achieved ratio and PSNR of the reloaded file; 5%: R <= achieved <= 1.05 R; line: "
          "the issue's 35 dB at 40:1 and 31 dB at 100:1 on Lego; x265 at the achieved ratio; "
          "best-mode gap = the envelope of the fixed settings at R minus x265 at R)")
    if not result.get("rate_control_available", True):
        print("  not measured: lightslab.compression has no compress_to_target")
        return
    if not rc:
        print("  not run (no --targets); benchmarks/ratecontrol.py runs the searches alone")
        return
    gaps = {(g["dataset"], g["mode"]): g for g in result.get("gaps", [])}
    print(f"{'set':9} {'asked':>6} {'got':>7} {'5%':>3} {'PSNR':>6} {'line':>9} {'search s':>8} "
          f"{'trials':>6} {'x265':>6} {'gap':>6} {'best gap':>8}  chosen")
    for r in rc:
        R = r["target_ratio"]
        bg = gaps.get((r["dataset"], "best"), {}).get(f"gap_db_at_{R:g}")
        if "ratio" not in r:
            why = r.get("error") or r.get("note", "")
            print(f"{r['dataset']:9} {R:6g} {'-':>7} {'-':>3} {'-':>6} {'-':>9} "
                  f"{_f(r.get('search_s'), '8.0f')} {'-':>6} {'-':>6} {'-':>6} "
                  f"{_f(bg, '+8.2f')}  {why[:70]}")
            continue
        line = "-"
        if "quality_line_db" in r:
            line = f"{r['quality_line_db']:g} {'ok' if r['quality_line_met'] else 'NO'}"
        print(f"{r['dataset']:9} {R:6g} {r['ratio']:7.1f} {'ok' if r['within_5pct'] else 'NO':>3} "
              f"{r['psnr_db']:6.2f} {line:>9} {r['search_s']:8.0f} {r['n_trials']:6d} "
              f"{_f(r.get('x265_db_at_ratio'), '6.2f')} {_f(r.get('gap_to_x265_db'), '+6.2f')} "
              f"{_f(bg, '+8.2f')}  {r['codec']}")


def print_tables(result: dict[str, Any]) -> None:
    """Every table; rate control (the issue's figures) last."""
    speed_table(result)
    rd_table(result)
    gap_table(result)
    print(f"\nwall time {result.get('wall_s', 0):.0f} s; per set: " + ", ".join(
        f"{s['name']} {s['wall_s']:.0f} s" for s in result.get("sets", [])))
    rate_control_table(result)

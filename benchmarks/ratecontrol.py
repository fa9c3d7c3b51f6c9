"""Rate control alone: ``compress_to_target`` on the compression benchmark's test sets, at
ratio and PSNR targets, each file reloaded and measured.

    .venv/bin/python benchmarks/ratecontrol.py [--sets lego16,lego13] [--ratios 40,100,200]
        [--psnrs 31,35 | --psnrs none] [--budget-s 300] [--json out.json]

``benchmarks/compression.py`` runs the same search per set beside the rate-distortion
curves and x265 (hours on every set); this script runs only the searches, so that every
set at every target fits in one sitting, and so that a pair (set, target) can be rerun
alone (``--sets lego13 --ratios 200 --psnrs none``).

Per row: the target, the achieved ratio (raw bytes, 3 per RGB sample, over the file's
bytes), the PSNR of the reloaded file against the source (``10 log10(255^2 / MSE)`` over
every RGB sample value), the chosen settings, the number of trials and the search's wall
time against its budget. A ratio target holds when the ratio lands in ``[R, 1.05 R]``; a
PSNR target when the PSNR is at least P (the search aims at ``[P, P + 0.1 dB]``, the
smallest file it finds there). PSNR targets: ``--psnrs`` for every set, or by default the
compression issue's lines on Lego (31 and 35 dB) and, on the other sets, the PSNR the
100:1 search reached, rounded down to 0.5 dB (the dual: asking for that quality should give
a file of about that size), or 30 dB where no 100:1 search ran. The table is printed last.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _compression_data import SETS  # noqa: E402

from lightslab.compression import (  # noqa: E402
    DEFAULT_BUDGET_S,
    compress_to_target,
    load_lfz,
    mse,
    psnr_from_mse,
    raw_bytes,
    settings_label,
)

DEFAULT_SETS = ("lego17", "lego16", "lego13", "lego9", "lego17x5", "dragon", "sim")
LEGO_PSNRS = (31.0, 35.0)  # the compression issue's quality lines


def _floats(text: str) -> list[float]:
    return [] if text.strip().lower() == "none" else [float(x) for x in text.split(",") if x]


def run_one(lf: Any, name: str, target: str, value: float, budget_s: float,
            folder: Path) -> dict[str, Any]:
    path = folder / f"{name}_{target}{value:g}.lfz"
    kw: dict[str, Any] = {"ratio": value} if target == "ratio" else {"psnr_db": value}

    def on_trial(t: Any) -> None:
        print(f"    {t.stage:8s} {settings_label(t.settings)}: {t.ratio:.1f}:1, "
              f"{t.psnr_db:.2f} dB, {t.time_s:.1f} s", file=sys.stderr, flush=True)

    t0 = time.perf_counter()
    row: dict[str, Any] = {"set": name, "target": target, "value": value, "budget_s": budget_s}
    try:
        res, trials = compress_to_target(lf, path, budget_s=budget_s, on_trial=on_trial, **kw)
    except ValueError as exc:  # RatioError / TargetError: no setting reaches the target
        row.update(error=str(exc), search_s=time.perf_counter() - t0, held=False)
        return row
    search_s = time.perf_counter() - t0
    p = psnr_from_mse(mse(lf, load_lfz(path)))
    ratio = raw_bytes(lf) / path.stat().st_size
    held = (value <= ratio <= 1.05 * value) if target == "ratio" else p >= value
    row.update(ratio=ratio, psnr_db=p, library_psnr_db=float(res.psnr_db),
               settings=settings_label(res.settings), n_trials=len(trials),
               search_s=search_s, notes=list(res.notes), held=held,
               budget_spent=any("budget" in n for n in res.notes))
    path.unlink()
    return row


def main(argv: list[str] | None = None) -> list[dict[str, Any]]:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--sets", default=",".join(DEFAULT_SETS),
                    help=f"comma list of {', '.join(SETS)}")
    ap.add_argument("--ratios", default="40,100,200", help="ratio targets, or none")
    ap.add_argument("--psnrs", default=None,
                    help="PSNR targets (dB) for every set, or none (default: see above)")
    ap.add_argument("--budget-s", type=float, default=DEFAULT_BUDGET_S,
                    help=f"each search's time budget, s (default {DEFAULT_BUDGET_S:g})")
    ap.add_argument("--json", type=Path, help="write the rows here (after every row)")
    args = ap.parse_args(argv)
    names = [n.strip() for n in args.sets.split(",") if n.strip()]
    unknown = [n for n in names if n not in SETS]
    if unknown:
        raise SystemExit(f"--sets: unknown {', '.join(unknown)}; choose from {', '.join(SETS)}")
    ratios = _floats(args.ratios)
    rows: list[dict[str, Any]] = []
    t_start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        for name in names:
            ts = SETS[name]
            lf = ts.load()
            print(f"{name}: {ts.description}", file=sys.stderr, flush=True)
            jobs: list[tuple[str, float]] = [("ratio", r) for r in ratios]
            for target, value in jobs:
                rows.append(run_one(lf, name, target, value, args.budget_s, Path(tmp)))
                _report(rows[-1])
                _dump(args.json, rows)
            if args.psnrs is not None:
                psnrs = _floats(args.psnrs)
            elif ts.kind == "lego":
                psnrs = list(LEGO_PSNRS)
            else:
                at100 = [r for r in rows if r["set"] == name and r["target"] == "ratio"
                         and r["value"] == 100 and "psnr_db" in r]
                psnrs = [math.floor(at100[0]["psnr_db"] * 2) / 2 if at100 else 30.0]
            for p in psnrs:
                rows.append(run_one(lf, name, "psnr", p, args.budget_s, Path(tmp)))
                _report(rows[-1])
                _dump(args.json, rows)
    print_table(rows, time.perf_counter() - t_start)
    return rows


def _report(r: dict[str, Any]) -> None:
    if "error" in r:
        print(f"  {r['target']} {r['value']:g}: {r['error']}", file=sys.stderr, flush=True)
    else:
        print(f"  {r['target']} {r['value']:g} -> {r['ratio']:.1f}:1 at {r['psnr_db']:.2f} dB "
              f"({r['settings']}), {r['n_trials']} trials, {r['search_s']:.0f} s",
              file=sys.stderr, flush=True)


def _dump(path: Path | None, rows: list[dict[str, Any]]) -> None:
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(rows, indent=1))


def print_table(rows: list[dict[str, Any]], total_s: float) -> None:
    print("\nRate control (compress_to_target): ratio targets hold in [R, 1.05 R], PSNR "
          "targets at P or better; PSNR of the reloaded file; search = wall s (budget)")
    head = (f"{'set':9s} {'target':>8s} {'ratio':>8s} {'PSNR dB':>8s} {'held':>5s} "
            f"{'trials':>6s} {'search s':>14s}  settings")
    print(head)
    print("-" * len(head))
    for r in rows:
        t = f"{r['value']:g}:1" if r["target"] == "ratio" else f"{r['value']:g} dB"
        if "error" in r:
            print(f"{r['set']:9s} {t:>8s} {'-':>8s} {'-':>8s} {'no':>5s} {'-':>6s} "
                  f"{r['search_s']:8.0f} ({r['budget_s']:.0f})  {r['error']}")
            continue
        spent = "*" if r["budget_spent"] else " "
        print(f"{r['set']:9s} {t:>8s} {r['ratio']:7.1f}: {r['psnr_db']:8.2f} "
              f"{'yes' if r['held'] else 'NO':>5s} {r['n_trials']:6d} "
              f"{r['search_s']:7.0f}{spent}({r['budget_s']:.0f})  {r['settings']}")
    n_held = sum(bool(r.get("held")) for r in rows)
    print(f"{n_held} of {len(rows)} targets held; * = budget ran out; total {total_s:.0f} s")


if __name__ == "__main__":
    main()

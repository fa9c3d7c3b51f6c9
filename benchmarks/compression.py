"""Compression over every test set: rate-distortion, rate control and random access.

Our VQ modes (the paper's among them) against per-view JPEG / WebP / JPEG 2000 (OpenCV)
and an x265 pseudo-video (ffmpeg, no random access), rate control at 40, 100 and 200:1,
and the speeds of every file.

    .venv/bin/python benchmarks/compression.py [--json out.json] [--quick | --full]
        [--sets lego17,dragon] [--targets 40,100,200] [--budget-s 120] [--plot PNG]

Test sets (``--sets``; see ``benchmarks/_compression_data.py``): Lego Knights as shipped
(``lego17``, 17 x 17 views of 256 x 256) and cropped to its middle 16 x 16, 13 x 13, 9 x 9
and 17 x 5 views (``lego16``, ``lego13``, ``lego9``, ``lego17x5``), the lightpack dragon
(``dragon``, 4 slabs of 4 x 4 x 128 x 128) and a simulated 4-slab field (``sim``: analytic
textured spheres and a plane, sampled exactly). ``--quick``: three small sets (Lego's middle
5 x 5 views, the dragon, a 4-slab simulated box of 4 x 4 x 128 x 128), fewer modes and peer qualities,
30 s rate-control budgets: a few minutes.

PSNR is ``10 log10(255^2 / MSE)`` over every RGB sample value (Table III), against the
decoded pixels we compressed; ratio = 3 bytes per RGB sample / compressed bytes; bits per
pixel = 24 / ratio. Peers are matched by size: each of our rows lists every peer's PSNR
interpolated (linearly in log ratio, on the peer's upper envelope) at the same ratio. The
gap to x265 at 40, 100 and 200:1 is each mode's envelope minus x265's at that ratio (a file
counts at every ratio from its own down to the smallest measured; "-" where either curve
does not reach it). Rate control: ``compress_to_target(ratio=R)`` per
target, timed as a whole; its file reloaded and its PSNR measured here
(``benchmarks/ratecontrol.py`` runs the searches alone, ratio and PSNR targets, every set). Speeds (see
``benchmarks/_compression_speed.py``) are measured for every file, as ratios against
baselines from the same run. The JSON is rewritten after each set, so a stopped run keeps
the sets it finished. Plots: one rate-distortion and one speed figure per set beside
``--plot`` (``<stem>_<set>.png``), and all sets' curves in ``--plot`` itself.
"""

from __future__ import annotations

import argparse
import inspect
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _compression_data import SETS, TestSet, datasets_dir, lego_knights, parse_sets  # noqa: E402
from _compression_peers import PEERS, curve_at_ratio, image_peers, peer_at_ratio, x265_peer  # noqa: E402
from _compression_plots import plot_rd, plot_speed  # noqa: E402
from _compression_speed import SpeedBaselines, bench_camera, render_pair_ms  # noqa: E402
from _compression_tables import print_tables  # noqa: E402

import lightslab.compression as lc  # noqa: E402
from lightslab.compression import CompressionSettings, compress_lightfield, load_lfz, mse, psnr_from_mse  # noqa: E402
from lightslab.lightfield import LightField  # noqa: E402

__all__ = ["SETS", "bench_camera", "datasets_dir", "label", "lego_knights", "main",
           "render_pair_ms"]

GAP_RATIOS = (40.0, 100.0, 200.0)
# the quality lines, stated on Lego Knights (as shipped and cropped)
QUALITY_LINES = {100.0: 31.0, 40.0: 35.0}


# -- our modes -------------------------------------------------------------------------------
def label(s: CompressionSettings) -> str:
    """A short name for a setting: mode, tile (U x V x T x S), codebook and the knobs
    that differ from their defaults."""
    V, U, T, S = s.tile
    k = f"k={s.codebook}" + (f"+{s.codebook2}" if s.mode == "residual" else "")
    if s.mode == "warp":
        k = "no residual"
    if s.predicts:
        k += f" R{s.ref_spacing} q{s.ref_quality} b{s.pred_block}"
        k += f" d{s.max_disparity:g}" if s.max_disparity != 8.0 else ""
        k += f" ph{s.phase}" if s.phase != 1 else ""
    if s.rd_lambda:
        k += f" rd{s.rd_lambda:g}"
    if s.entropy != "zstd":
        k += f" {s.entropy}"
    return f"{s.mode} {U}x{V}x{T}x{S} {k}"


def run_mode(lf: LightField, s: CompressionSettings, path: Path, dataset: str) -> dict[str, Any]:
    """Compress, reload (stage 1), measure PSNR of the full decode; one table row."""
    res = compress_lightfield(lf, path, s, measure=False)
    t0 = time.perf_counter()
    src = load_lfz(path)
    load_s = time.perf_counter() - t0
    m = mse(lf, src)
    return {
        "dataset": dataset, "codec": label(s), "mode": s.mode, "random_access": True,
        "settings": s.to_dict(), "bytes": res.file_bytes, "ratio": res.ratio,
        "bpp": 24.0 / res.ratio, "psnr_db": psnr_from_mse(m), "mse": m,
        "train_s": res.times_s["train"], "encode_s": res.times_s["encode"],
        "predict_s": res.times_s.get("predict", 0.0),
        "load_s": load_s, "n_train": res.n_train,
    }


def predictive_modes(quick: bool) -> list[CompressionSettings]:
    """Sparse references (every 8th view, big residual tiles) for high ratios; dense ones
    (every 4th view, the paper's tiles) for high quality; warp (the prediction alone,
    half-pixel phases) with both; and the dense k=1024 file again with a 2 px disparity
    range, small enough for its decoder to hold the warped prediction."""
    p = CompressionSettings(mode="predictive", pred_block=4, pred_block_uv=4, entropy="ppmd")
    w = p.with_(mode="warp", codebook=1)
    out = [p.with_(tile=(4, 4, 2, 2), codebook=256, ref_spacing=8, ref_quality=95),
           p.with_(tile=(2, 2, 2, 2), codebook=256, ref_spacing=4, ref_quality=90),
           w.with_(ref_spacing=8, ref_quality=95), w.with_(ref_spacing=4, ref_quality=90)]
    if not quick:
        out.insert(1, p.with_(tile=(4, 4, 2, 2), codebook=1024, ref_spacing=8, ref_quality=95))
        out.append(p.with_(tile=(2, 2, 2, 2), codebook=1024, ref_spacing=4, ref_quality=90,
                           rd_lambda=200.0))
        out.append(p.with_(tile=(2, 2, 2, 2), codebook=1024, ref_spacing=4, ref_quality=90,
                           rd_lambda=200.0, max_disparity=2.0))
    return out


def mode_list(kind: str, quick: bool, full: bool) -> list[CompressionSettings]:
    """The fixed settings whose files draw each mode's rate-distortion curve: ``kind``
    ``lego`` (one dense slab) or ``multi`` (several small slabs)."""
    base = CompressionSettings()
    if kind == "lego":
        paper = [256, 1024] if quick else [64, 256, 1024, 4096]
        ours: list[CompressionSettings] = [base.with_(mode="ordered", codebook=k)
                                           for k in ([256, 1024] if quick else [256, 4096])]
        if not quick:
            ours.append(base.with_(mode="residual", codebook=1024, codebook2=64))
            ours.append(base.with_(mode="ordered", codebook=1024, entropy="ppmd"))
        if full:
            ours += [base.with_(mode="ycc", codebook=4096),
                     base.with_(mode="ordered", codebook=16384),
                     base.with_(mode="ordered", codebook=4096, tile=(4, 4, 2, 2)),
                     base.with_(mode="residual", codebook=4096, codebook2=256),
                     base.with_(mode="ordered", codebook=1024, shear="auto")]
        ours += predictive_modes(quick)
    else:
        paper = [256, 1024] if quick else [64, 256, 1024]
        ours = [base.with_(mode="ordered", codebook=1024)]
        ours += predictive_modes(True)
        ours += [base.with_(mode="ordered", codebook=k, tile=(1, 1, 2, 2))  # 12-d, 2D tiles
                 for k in ((1024,) if quick else (1024, 4096))]
        if not quick:
            ours.append(base.with_(mode="residual", codebook=1024, codebook2=64))
    return [base.with_(mode="paper", codebook=k) for k in paper] + ours


def mode_gaps(rows: list[dict[str, Any]], peers: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per mode (and for all our modes together, ``best``): the envelope's PSNR at each
    of :data:`GAP_RATIOS` and its gap to x265 there; None where a curve stops short."""
    out = []
    modes = sorted({r["mode"] for r in rows})
    for mode in [*modes, "best"]:
        pts = [(r["ratio"], r["psnr_db"]) for r in rows if mode in ("best", r["mode"])]
        g: dict[str, Any] = {"dataset": rows[0]["dataset"], "mode": mode, "files": len(pts),
                             "ratio_range": [min(p[0] for p in pts), max(p[0] for p in pts)]}
        for R in GAP_RATIOS:
            ours = curve_at_ratio(pts, R)
            x265 = peer_at_ratio(peers, "x265", R)
            g[f"psnr_db_at_{R:g}"] = ours
            g[f"x265_db_at_{R:g}"] = x265
            g[f"gap_db_at_{R:g}"] = None if ours is None or x265 is None else ours - x265
        out.append(g)
    return out


# -- rate control ----------------------------------------------------------------------------
def _settings_of(s: Any) -> CompressionSettings:
    return s if isinstance(s, CompressionSettings) else CompressionSettings.from_dict(dict(s))


def _print_trial(t: Any) -> None:
    print(f"    trial {label(_settings_of(t.settings))}: {t.ratio:.1f}:1, {t.psnr_db:.2f} dB, "
          f"{t.time_s:.0f} s", file=sys.stderr, flush=True)


def rate_control_rows(lf: LightField, dataset: str, targets: list[float],
                      budget_s: float | None, folder: Path,
                      peers: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """``compress_to_target(ratio=R)`` for each target: asked and achieved ratio, PSNR of
    the reloaded file, the search's wall time and trials, and x265 at the achieved ratio.
    One row per target saying it was not run where the library has no rate control."""
    fn = getattr(lc, "compress_to_target", None)
    if fn is None:
        return [{"dataset": dataset, "target_ratio": R, "available": False,
                 "note": "lightslab.compression.compress_to_target not present"}
                for R in targets]
    rows = []
    for R in targets:
        path = folder / f"{dataset}_target{R:g}.lfz"
        kw: dict[str, Any] = {"ratio": R}
        if budget_s is not None:
            kw["budget_s"] = budget_s
        if "on_trial" in inspect.signature(fn).parameters:  # progress: each trial as it ends
            kw["on_trial"] = _print_trial
        t0 = time.perf_counter()
        try:
            res, trials = fn(lf, path, **kw)
        except ValueError as exc:  # RatioError and kin: no setting reaches R
            rows.append({"dataset": dataset, "target_ratio": R, "available": True,
                         "error": str(exc), "search_s": time.perf_counter() - t0})
            print(f"  target {R:g}:1: {exc}", file=sys.stderr, flush=True)
            continue
        search_s = time.perf_counter() - t0
        src = load_lfz(path)
        p = psnr_from_mse(mse(lf, src))
        ratio = lc.raw_bytes(lf) / path.stat().st_size
        x265 = peer_at_ratio(peers, "x265", ratio)
        s = _settings_of(res.settings)
        tried = [{"codec": label(_settings_of(t.settings)), "ratio": float(t.ratio),
                  "psnr_db": float(t.psnr_db), "time_s": float(t.time_s),
                  "stage": getattr(t, "stage", ""), "chosen": bool(t.chosen)}
                 for t in trials]
        row = {"dataset": dataset, "target_ratio": R, "available": True,
               "ratio": ratio, "psnr_db": p, "library_psnr_db": float(res.psnr_db),
               "bytes": path.stat().st_size, "codec": label(s), "mode": s.mode,
               "settings": s.to_dict(), "search_s": search_s, "budget_s": budget_s,
               "trials": tried, "n_trials": len(tried), "notes": list(res.notes),
               "within_5pct": R <= ratio <= 1.05 * R,
               "x265_db_at_ratio": x265, "gap_to_x265_db": None if x265 is None else p - x265,
               "path": path}
        want = QUALITY_LINES.get(R) if dataset.startswith("lego") else None
        if want is not None:
            row["quality_line_db"] = want
            row["quality_line_met"] = p >= want
        rows.append(row)
        print(f"  target {R:g}:1 -> {ratio:.1f}:1 at {p:.2f} dB ({row['codec']}), "
              f"{len(tried)} trials, {search_s:.0f} s", file=sys.stderr, flush=True)
    return rows


# -- main ------------------------------------------------------------------------------------
def run_set(ts: TestSet, args: argparse.Namespace, folder: Path,
            result: dict[str, Any]) -> None:
    """Every measurement of one test set, appended to ``result``."""
    t_set = time.perf_counter()
    lf = ts.load()
    name = ts.name
    print(f"[{name}] {ts.description}: {lf.n_samples / 1e6:.1f} M samples", file=sys.stderr,
          flush=True)
    peers = image_peers(lf, name, args.quick) + x265_peer(lf, name, args.quick)
    ours = []
    for i, s in enumerate(mode_list(ts.kind, args.quick, args.full)):
        path = folder / f"{name}{i}.lfz"
        r = run_mode(lf, s, path, name)
        for peer in PEERS:
            r[f"{peer}_db_at_ratio"] = peer_at_ratio(peers, peer, r["ratio"])
        print(f"  {r['codec']}: {r['psnr_db']:.2f} dB at {r['ratio']:.1f}:1 "
              f"(train {r['train_s']:.1f} s, encode {r['encode_s']:.1f} s)",
              file=sys.stderr, flush=True)
        ours.append((r, path))
    rows = [r for r, _ in ours]
    rc = rate_control_rows(lf, name, args.targets, args.budget_s, folder, peers)
    # speeds of every file (the rate-controlled ones too), against this set's baselines
    base = SpeedBaselines(lf, 2_000_000 if args.quick else 8_000_000, 5 if args.quick else 12)
    files = [(r["codec"], r["mode"], r["psnr_db"], r["ratio"], p) for r, p in ours]
    files += [(f"target {x['target_ratio']:g}:1: {x['codec']}", x["mode"], x["psnr_db"],
               x["ratio"], x.pop("path")) for x in rc if "path" in x]
    for fname, mode, p, ratio, path in files:
        sp = base.row(load_lfz(path), name, fname, mode, p, ratio)
        print(f"  {fname}: fetch_many {sp['fetch_many_msps']:.0f} M/s ({sp['layout']}), "
              f"render {sp['render_ms']:.1f} ms ({sp['render_vs_raw']:.2f}x raw)",
              file=sys.stderr, flush=True)
        result["speed"].append(sp)
    result["rows"] += rows + peers
    result["gaps"] += mode_gaps(rows, peers)
    result["rate_control"] += rc
    result["sets"].append({"name": name, "description": ts.description,
                           "n_samples": lf.n_samples,
                           "slabs": [list(s.shape) for s in lf.slabs],
                           "wall_s": time.perf_counter() - t_set})


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--json", type=Path, help="write the results here (after every set)")
    ap.add_argument("--plot", type=Path, default=REPO / "out" / "bench" / "compression_rd.png",
                    help="rate-distortion plot of every set (PNG); per-set plots beside it")
    ap.add_argument("--quick", action="store_true",
                    help="three small sets, fewer modes and qualities, 30 s rate-control budgets")
    ap.add_argument("--full", action="store_true", help="more modes on Lego (slow)")
    ap.add_argument("--sets", "--datasets", dest="sets", default="",
                    help=f"comma list of {', '.join(SETS)} (default: every set; --quick: "
                    "lego5,dragon,sim-small)")
    ap.add_argument("--targets", default=",".join(f"{r:g}" for r in GAP_RATIOS),
                    help="rate-control target ratios, comma list")
    ap.add_argument("--budget-s", type=float, default=None,
                    help="time budget of each rate-control search, s (default 120; --quick 30)")
    args = ap.parse_args(argv)
    try:
        args.targets = [float(x) for x in args.targets.split(",") if x.strip()]
    except ValueError:
        ap.error(f"--targets: expected numbers separated by commas, got {args.targets!r}")
    if args.budget_s is None:  # the library's 300 s per target would make the full run hours
        args.budget_s = 30.0 if args.quick else 120.0
    args.set_list = parse_sets(args.sets, args.quick)
    return args


def main(argv: list[str] | None = None) -> dict[str, Any]:
    args = parse_args(argv)
    result: dict[str, Any] = {
        "rows": [], "speed": [], "gaps": [], "rate_control": [], "sets": [],
        "targets": args.targets, "budget_s": args.budget_s, "quick": args.quick,
        "rate_control_available": hasattr(lc, "compress_to_target"),
        "machine": {"cpus": os.cpu_count(), "load_at_start": os.getloadavg()[0]}}
    t_start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        for ts in args.set_list:
            run_set(ts, args, Path(tmp), result)
            result["wall_s"] = time.perf_counter() - t_start
            if args.json:
                args.json.parent.mkdir(parents=True, exist_ok=True)
                args.json.write_text(json.dumps(result, indent=1, default=float))
    result["wall_s"] = time.perf_counter() - t_start
    if args.json:
        args.json.write_text(json.dumps(result, indent=1, default=float))
    if args.plot:
        written = plot_rd(result, args.plot) + plot_speed(result, args.plot)
        print(f"plots: {', '.join(str(p) for p in written)}", file=sys.stderr)
    print_tables(result)
    return result


if __name__ == "__main__":
    main()

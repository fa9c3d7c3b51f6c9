"""From each benchmark's JSON to the report's knobs: one :class:`Knob` per knob of the
issue's list, each point a setting as measured (nothing here measures or invents).

Every function takes the JSON of one benchmark and returns its knobs; a key a benchmark
did not write (an older JSON, a sweep it skipped) drops that knob, never the report.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Callable
from typing import Any

from report_model import Knob, Point, spread

J = dict[str, Any]
INF = math.inf


def _f(x: Any) -> float:
    return math.nan if x is None else float(x)


def render_knobs(r: J) -> list[Knob]:
    n = r.get("frames", 0)
    size = "x".join(map(str, r.get("frame", [512, 512])))
    lfd = r.get("light_field", {})
    lf = f"{lfd.get('slabs', 4)} slabs {lfd.get('uv', ['?'])[0]}^2 x {lfd.get('st', ['?'])[0]}^2"
    out = [Knob(
        "viewer interpolation", "render", "ms/frame", "PSNR dB vs exact rays",
        f"{size} frame, {lf}; median of {n} frames (compiled kernel) on {r.get('threads')} "
        "threads; PSNR against exact ray evaluation of the analytic scene",
        "the plain numpy renderer, same mode, same run",
        [Point(m, v["ms_per_frame"], v["psnr_db"], n, v.get("spread"),
               {"numpy ms": v["baseline_ms_per_frame"],
                "x faster than numpy": v["speedup_vs_baseline"]})
         for m, v in r["modes"].items()])]
    ap = r.get("apertures") or {}
    if ap:
        out.append(Knob(
            "viewer aperture", "render", "ms/frame", "PSNR dB vs exact rays",
            f"uvst, synthetic aperture N x N uv samples focused on st, {size}; median of {n} "
            "frames; PSNR against the exact pinhole rays (a wider aperture blurs what lies "
            "off the st plane: it trades aliasing for blur)",
            "aperture 1, same run",
            [Point(f"aperture {a}", v["ms_per_frame"], v["psnr_db"], n, v.get("spread"),
                   {"x aperture 1": v.get("ratio_vs_aperture_1")}) for a, v in ap.items()]))
    return out


def lfz_knobs(c: J) -> list[Knob]:
    """Raw samples against each ``.lfz`` file: uvst render time (512 x 512) and the file's
    PSNR against the samples it was made from, per dataset."""
    out = []
    for ds in sorted({s["dataset"] for s in c.get("speed", [])}):
        sp = [s for s in c["speed"] if s["dataset"] == ds and s.get("render_ms")]
        if not sp:
            continue
        raw = [s["raw_render_ms"] for s in sp]
        pts = [Point("raw samples", statistics.median(raw), INF, len(raw), spread(raw),
                     {"ratio": 1.0})]
        pts += [Point(s["file"], s["render_ms"], s["psnr_db"], 12, None,
                      {"x raw": s["render_vs_raw"], "ratio": s["ratio"]}) for s in sp]
        out.append(Knob(
            f"viewer raw vs .lfz layout ({ds})", "compression", "ms/frame",
            "PSNR dB vs raw samples",
            "uvst 512x512 render, best of 12 interleaved with raw samples; raw's time is the "
            "median of its interleaved runs (spread over files); PSNR of the file over every "
            "RGB sample", "raw samples through the same renderer, interleaved, same run", pts))
    return out


def lfz_sweep_knob(c: J) -> list[Knob]:
    """Raw samples against every file of the compression sweep (``report_compression``)."""
    rows = {r["codec"]: r for rs in c.get("knobs", {}).values() for r in rs
            if r.get("render_ms")}
    if not rows:
        return []
    raw = [r["raw_render_ms"] for r in rows.values()]
    n = next(iter(rows.values())).get("render_rounds", 1)
    # raw's best over all its interleaved runs: the same statistic as each file's time
    pts = [Point("raw samples", min(raw), INF, len(raw), spread(raw))]
    pts += [Point(k, r["render_ms"], r["psnr_db"], n, None,
                  {"x raw": r["render_vs_raw"], "ratio": r["ratio"]}) for k, r in rows.items()]
    return [Knob(
        f"viewer raw vs .lfz layout ({c.get('data', '')})", "report_compression", "ms/frame",
        "PSNR dB vs raw samples",
        f"uvst 512x512 render, best of {n} interleaved with raw samples; raw's time is its "
        "best over all its interleaved runs (spread of its bests over files); PSNR of the "
        "file over every "
        "RGB sample", "raw samples through the same renderer, interleaved, same run", pts)]


def lfz_views_knob(v: J, c: J | None) -> list[Knob]:
    """``compression_views``: the same files over five poses; PSNR from ``compression``."""
    ds = v.get("dataset", "lego16")  # the compression benchmark's set the views rendered
    psnr = {r["codec"]: r["psnr_db"] for r in (c or {}).get("rows", [])
            if r.get("dataset") == ds and "mode" in r}
    by: dict[str, list[J]] = {}
    for r in v.get("rows", []):
        by.setdefault(r["file"], []).append(r)
    pts = [Point("raw samples", 1.0, INF, 2, None)]
    for f, rows in by.items():
        ratios = [r["render_vs_raw"] for r in rows]
        pts.append(Point(f, statistics.median(ratios), _f(psnr.get(f)), 2, None,
                         {"views": len(rows), "worst x raw": max(ratios)}))
    return [Knob("viewer .lfz layout over five views (lego)", "compression_views",
                 "x raw render time", "PSNR dB vs raw samples",
                 "median over five poses (256 to 1024 px) of the render-time ratio to raw, "
                 "each the smaller of two best-of-8 interleaved measurements; PSNR from the "
                 "compression benchmark's file of the same settings (missing: not run)",
                 "raw samples, interleaved, same run", pts)]


def viewer_knobs(v: J) -> list[Knob]:
    """CPU renderer against the browser viewer (``benchmarks/viewer.py``)."""
    out = []
    for mode in sorted({r["mode"] for r in v.get("rows", [])}):
        rows = [r for r in v["rows"] if r["mode"] == mode]
        raw_cpu = [r["cpu_ms_per_frame"] for r in rows if r["layout"] == "raw"]
        pts = [Point("CPU raw", raw_cpu[0], INF, v.get("frames", 1), None)] if raw_cpu else []
        for r in rows:
            pts.append(Point(f"browser {r['layout']}", r["page_ms_per_frame"],
                             _f(r.get("psnr_vs_cpu_db")), v.get("frames", 1), None,
                             {"x CPU speed": r.get("speed_vs_cpu"),
                              "texture vs raw": r.get("texture_vs_raw")}))
        out.append(Knob(
            f"viewer CPU vs browser ({mode})", "viewer", "ms/frame", "PSNR dB vs CPU render",
            f"{v.get('browser', 'browser')}, {v.get('data', '')}; median over "
            f"{v.get('cameras')} cameras of the best of 3 x {v.get('frames')} frames; PSNR of "
            "the page's frame against the CPU renderer's (the reference, shown as exact)",
            "the CPU renderer (compiled kernel) on the same cameras, same run", pts))
    return out


def filter_knobs(c: J) -> list[Knob]:
    out = []
    for case, v in c.get("filters", {}).get("cases", {}).items():
        pts = []
        for f, x in v["filters"].items():
            pts.append(Point(f"{f} (cv2)", x["ms_fast"], x["psnr_fast_db"], c.get("repeat", 5),
                             x.get("ms_fast_spread"),
                             {"x bilinear speed": x.get("speed_ratio_vs_bilinear")}))
            if "ms_exact" in x:
                pts.append(Point(f"{f} (exact float64)", x["ms_exact"], x["psnr_exact_db"],
                                 max(3, c.get("repeat", 5) // 3), x.get("ms_exact_spread"),
                                 {"cv2 vs exact dB": x.get("psnr_fast_vs_exact_db")}))
        out.append(Knob(
            f"reprojection filter, {case.split(':')[0]}", "calibration", "ms/image",
            "PSNR dB vs exact st image",
            f"640x480 capture onto a 256x256 st grid ({case}); median ms; PSNR against the "
            "exact st texture over the valid interior", "bilinear (cv2), same run", pts))
    sim = c.get("sim")
    if sim:
        out.append(Knob(
            "reprojection filter, through the simulation", "calibration", "ms/image",
            "PSNR dB vs ideal slab (mean of 4)",
            "sim rig 640x640 captures at 4 uv positions reprojected onto 256x256 st; mean of "
            "4 medians of 5; PSNR against the sim's ideal sheared-perspective slab",
            "the other filters on the same captures", [
                Point(f, x["ms"], x["psnr_db_mean"], 5, None, {"PSNR min dB": x["psnr_db_min"]})
                for f, x in sim.items()]))
    return out


def calibration_knobs(c: J) -> list[Knob]:
    out = []
    poses = c.get("poses") or {}
    if poses:
        out.append(Knob(
            "calibration board poses", "calibration", "s solve", "px RMS true projection error",
            f"OPENCV8, iid corner noise {c.get('noise_px')} px; mean solve time over "
            "noise draws and pose sets; RMS over draws of the true projection error inside "
            "the corners' hull", "the 10-pose solve, same run",
            [Point(f"{n} poses", p["solve_s"], p["true_error_px_rms"], p.get("draws", 3),
                   p.get("solve_spread"),
                   {"reported uncertainty px": p["uncertainty_px_rms"],
                    "focal error %": p["focal_error_pct"],
                    "x 10-pose time": p["time_ratio_vs_first"]}) for n, p in poses.items()],
            higher_is_better=False))
    models = c.get("models") or {}
    if models:
        out.append(Knob(
            "calibration lens model", "calibration", "s solve", "px RMS true projection error",
            "30 poses, one solve each", "the OPENCV8 solve, same run",
            [Point(m, x["solve_s"], x["true_error_px_rms"], 1, None,
                   {"reported uncertainty px": x["uncertainty_px_rms"],
                    "x opencv8 time": x["time_ratio_vs_opencv8"]}) for m, x in models.items()],
            higher_is_better=False))
    return out


def compression_knobs(c: J) -> list[Knob]:
    out = []
    base = c.get("base", "the base setting")
    for name, rows in c.get("knobs", {}).items():
        pts = [Point(r["setting"], r["train_s"] + r["encode_s"], r["psnr_db"], 1, None,
                     {"ratio": r["ratio"], "train s": r["train_s"], "encode s": r["encode_s"],
                      "decode s": r["decode_s"], "decode spread": r.get("decode_spread")},
                     third=r["ratio"]) for r in rows]
        out.append(Knob(
            name, "report_compression", "s train + encode", "PSNR dB vs raw samples",
            f"{c.get('data')}; one training and encoding run per setting (deterministic in its "
            "seed; its noise is not measured); decode (read + full dequantisation) median of "
            "3; never worth it = another setting at least as fast, as accurate and as small",
            f"{base}, same run", pts, third_name="ratio"))
    return out


def scan_knobs(s: J) -> list[Knob]:
    out = []
    for key, name, base in (("uv_density", "scan uv grid density", "the 3x3 grid"),
                            ("settle_tolerance", "scan settle tolerance (servo dynamics)",
                             "the kinematic rig with the rig file's tolerance")):
        rows = s.get(key) or []
        pts = [Point(r["label"], _f(r.get("scan_s")), _f(r.get("psnr_db")), r.get("runs", 1),
                     r.get("spread"),
                     {"images": r["images"], "pointing mm": r.get("pointing_mm_max"),
                      "pointing deg": r.get("pointing_deg_max"),
                      "faults": len(r.get("faults", []))}) for r in rows]
        if pts:
            out.append(Knob(
                name, "report_scan", "s scan", "novel-view PSNR dB vs sim truth",
                f"daemon scans over the twins at time scale {s.get('time_scale')}, st "
                f"{s.get('st', ['?'])[0]}^2, one orientation; median of {s.get('repeat')} scans;"
                " novel view 80x80 off every grid; pointing = largest commanded - read-back",
                f"{base}, same run", pts,
                notes=[f"{r['label']}: {f}" for r in rows for f in r.get("faults", [])]))
    return out


def sim_costs(s: J) -> Knob:
    """Each effect alone: a cost with no accuracy axis (realism is what it buys)."""
    sp = s.get("effects_spread", {})
    pts = [Point(k, v, math.nan, s.get("frames", 10), sp.get(k),
                 {"x none": s["effects_ratio_vs_none"].get(k)})
           for k, v in s["effects_ms"].items()]
    u = s.get("unlisted_effects")
    notes = []
    if u:
        pts.append(Point("bare pinhole render", u["pinhole_ms"], math.nan, s.get("frames", 10),
                         None, {"x none": u["pinhole_ms"] / s["effects_ms"]["none"]}))
        notes.append(
            f"An effect the scene does not list costs nothing: with none listed, render() "
            f"takes {u['render_ms']:.2f} ms against {u['pinhole_ms']:.2f} ms for the bare "
            f"pinhole render of the same view, interleaved (x{u['ratio']:.2f}); same pixels: "
            f"{u['identical_pixels']}; effect hooks with none listed: "
            f"{'none' if u['no_effect_hooked'] else 'SOME'}; with one listed, only that one "
            f"is hooked: {u['only_the_listed_effect_runs']}.")
    return Knob("simulation effect cost", "sim", "ms/frame", "", (
        f"256x256 frame of the default scene, MuJoCo offscreen ({s.get('backend')}); fastest "
        f"of {s.get('frames', 10)} after a warm-up, each effect alone interleaved with the "
        "no-effect frame"), "the no-effect frame, interleaved, same run", pts, notes=notes)


def drivers_costs(d: J) -> Knob:
    return Knob("driver round trip (context)", "drivers", "ms", "", (
        "median round trip per protocol over the twins"),
        "raw bytes through a pty or TCP echo, same run",
        [Point(x["protocol"], x["ms"], math.nan, 200, None, {"x transport": x["ratio"]})
         for x in d.get("latency", [])])


def daemon_costs(s: J) -> Knob:
    return Knob("daemon scan (context)", "scan", "s wall", "", (
        "sim scans end to end through the daemon; median round"),
        "the same poses through the bare drivers, same run",
        [Point(r["label"], r["wall_s"], math.nan, len(r.get("walls_s", [1])),
               spread(r.get("walls_s", [])),
               {"images": r["images"], "x bare": r.get("vs_bare"),
                "overhead ms/image": r.get("overhead_ms"),
                "estimate error %": r.get("estimate_err_pct")}) for r in s.get("rows", [])])


#: benchmark name -> (its knobs from its JSON and, where used, the others' JSON)
def depth_knobs(d: J) -> list[Knob]:
    """The depth estimator's knobs (estimation time against hold-out PSNR) and the render
    modes' frame times (benchmarks/depth.py)."""
    nk, nw = d.get("kept_views", ["?", "?"]), d.get("withheld_views", "?")
    held = (f"{d.get('dataset', 'Lego Knights').rstrip('/').split('/')[-1]}: {nk[0]} x {nk[1]}"
            f" views kept, {nw} withheld views rendered and compared with the photographs")
    rows = d.get("rows", [])
    out = [Knob(
        "depth estimator", "depth", "s (estimate)", "PSNR dB, withheld views",
        f"{held}; wall-clock estimation time of one run per setting",
        "uvst with the fixed focal plane, same run (0 s: nothing to estimate)",
        [Point(r["method"], _f(r["estimate_s"]), _f(r["psnr_db"]), 1, None,
               {"worst view dB": r.get("worst_db"),
                "lowest gain vs uvst dB": r.get("min_gain_vs_uvst_db")})
         for r in rows if not r["method"].startswith("uv (")])]
    ft = d.get("frame_time", {})
    by: dict[str, J] = {}
    for r in rows:  # the first row of each method: its default setting
        by.setdefault(r["method"].split(":")[0].split(" (")[0], r)
    if ft and "uvst" in by and "depth" in by:
        pts = []
        for view in ("uv", "camera"):
            for mode in ("uvst", "depth"):
                t = ft.get(f"{view}_{mode}")
                if t:
                    pts.append(Point(f"{mode}, {view} view", _f(t["median_ms"]),
                                     _f(by[mode]["psnr_db"]), d.get("frames", 1),
                                     t.get("spread"), {"x uvst": t.get("ratio_to_uvst")}))
        out.append(Knob(
            "render mode with depth", "depth", "ms/frame", "PSNR dB, withheld views",
            f"{held}; median frame time of {d.get('frames', '?')} frames per timed run "
            "(PSNR is the hold-out's, over uv views)",
            "uvst, same view, same run", pts))
    return out


MAKERS: dict[str, Callable[[J, dict[str, J]], list[Knob]]] = {
    "depth": lambda r, _: depth_knobs(r),
    "render": lambda r, _: render_knobs(r),
    "viewer": lambda r, _: viewer_knobs(r),
    "compression": lambda r, _: lfz_knobs(r),
    "compression_views": lambda r, a: lfz_views_knob(r, a.get("compression")),
    "calibration": lambda r, _: filter_knobs(r) + calibration_knobs(r),
    "report_compression": lambda r, _: lfz_sweep_knob(r) + compression_knobs(r),
    "report_scan": lambda r, _: scan_knobs(r),
    "sim": lambda r, _: [sim_costs(r)],
    "drivers": lambda r, _: [drivers_costs(r)],
    "scan": lambda r, _: [daemon_costs(r)],
}

"""Renderer benchmark: 512 x 512 views of a 4-slab, 32 x 32 x 256 x 256 light field.

For each mode: median ms per frame over >= 20 frames for the compiled kernel and, in the
same run, for the plain vectorised-numpy renderer (the baseline), their ratio, and PSNR
against exact ray evaluation of the analytic scene the slabs were sampled from. Then the
synthetic aperture (uvst, N x N uv samples per pixel, focused on st; ``--apertures``):
ms per frame, its ratio to aperture 1 measured in the same run, and PSNR against the same
exact (pinhole) rays. Each time's spread over its frames, (max - min) / median, is in the
JSON.

    .venv/bin/python benchmarks/render.py [--json out/bench/render.json] [--frames 20]
        [--quick] [--apertures 1,2,3,4]
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from _timing import time_runs
from rich.console import Console
from rich.table import Table

from lightslab.lightfield import AnalyticScene, LightField, PinholeCamera, four_slab_box, look_at
from lightslab.viewer import render_camera, render_camera_numpy

CACHE = Path(os.environ.get("LIGHTSLAB_BENCH_CACHE", "out/bench/cache"))


def bench_scene() -> AnalyticScene:
    """A textured sphere astride the st planes in front of a checkered card."""
    return (
        AnalyticScene()
        .add_sphere([0, 0, 0], 0.9, freq=2.0)
        .add_plane([0, 0, -0.3], [1, 0, 0], [0, 1, 0], (1.05, 1.05), freq=1.0, checker=0.25)
    )


def bench_lightfield(uv_n: int, st_n: int, console: Console) -> LightField:
    slabs = four_slab_box(half_uv=4.0, half_st=1.1, uv_n=uv_n, st_n=st_n)
    path = CACHE / f"four_slab_{uv_n}x{st_n}_v1.npy"
    if path.exists():
        samples = np.load(path, mmap_mode="r")
        return LightField(slabs, [np.ascontiguousarray(samples[k]) for k in range(4)])
    scene = bench_scene()
    t0 = time.perf_counter()
    with console.status(f"sampling 4 x {uv_n}^2 x {st_n}^2 rays from the analytic scene"):
        samples = np.stack([scene.sample_slab(s) for s in slabs])
    console.print(f"sampled the light field in {time.perf_counter() - t0:.1f} s")
    CACHE.mkdir(parents=True, exist_ok=True)
    np.save(path, samples)
    return LightField(slabs, list(samples))


def bench_camera(size: int) -> PinholeCamera:
    angle = np.deg2rad(30.0)
    eye = np.array([3.2 * np.sin(angle), 0.4, 3.2 * np.cos(angle)])
    f = 0.5 * size / np.tan(np.deg2rad(21.0))
    c = (size - 1) / 2
    return PinholeCamera(f, f, c, c, size, size, look_at(eye, [0, 0, 0]))


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return float("inf") if mse == 0 else 10 * np.log10(255.0**2 / mse)


def timed_ms(fn: Callable[[], object], frames: int) -> tuple[float, float]:
    """Median ms over ``frames`` calls and the spread (max - min) / median."""
    t = time_runs(fn, repeat=frames, warmup=0)
    return t.median_ms, t.spread


def median_ms(fn: Callable[[], object], frames: int) -> float:
    return timed_ms(fn, frames)[0]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--json", type=Path, help="write results as JSON here")
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--baseline-frames", type=int, default=5)
    ap.add_argument("--uv", type=int, default=32)
    ap.add_argument("--st", type=int, default=256)
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--apertures", default="1,2,3,4", help="synthetic apertures to time")
    ap.add_argument("--quick", action="store_true", help="5 frames (2 for the baseline)")
    args = ap.parse_args()
    if args.quick:
        args.frames, args.baseline_frames = min(args.frames, 5), min(args.baseline_frames, 2)
    console = Console()
    import numba

    lf = bench_lightfield(args.uv, args.st, console)
    cam = bench_camera(args.size)
    truth = bench_scene().render(cam)
    t0 = time.perf_counter()
    render_camera(lf, cam, "uvst")
    console.print(f"first frame (compile or cache load, packing): {time.perf_counter() - t0:.1f} s")
    modes: dict[str, dict[str, float]] = {}
    for mode in ("nearest", "uv", "uvst"):
        render_camera(lf, cam, mode)
        ms, ms_spread = timed_ms(lambda m=mode: render_camera(lf, cam, m), args.frames)
        base_ms, base_spread = timed_ms(lambda m=mode: render_camera_numpy(lf, cam, m),
                                        args.baseline_frames)
        img = render_camera(lf, cam, mode)
        modes[mode] = {
            "ms_per_frame": round(ms, 3),
            "baseline_ms_per_frame": round(base_ms, 3),
            "speedup_vs_baseline": round(base_ms / ms, 2),
            "psnr_db": round(psnr(img, truth), 2),
            "psnr_vs_baseline_db": round(psnr(img, render_camera_numpy(lf, cam, mode)), 2),
            "spread": round(ms_spread, 3),
            "baseline_spread": round(base_spread, 3),
        }
    apertures: dict[str, dict[str, float]] = {}
    for a in (int(x) for x in args.apertures.split(",") if x.strip()):
        render_camera(lf, cam, "uvst", aperture=a)
        ms, ms_spread = timed_ms(lambda a=a: render_camera(lf, cam, "uvst", aperture=a),
                                 args.frames)
        apertures[str(a)] = {"ms_per_frame": round(ms, 3), "spread": round(ms_spread, 3),
                             "psnr_db": round(psnr(render_camera(lf, cam, "uvst", aperture=a),
                                                   truth), 2)}
    if "1" in apertures:
        for r in apertures.values():
            r["ratio_vs_aperture_1"] = round(r["ms_per_frame"] / apertures["1"]["ms_per_frame"],
                                             3)
    result = {
        "modes": modes,
        "apertures": apertures,
        "cores": os.cpu_count(),
        "threads": numba.get_num_threads(),
        "frame": [args.size, args.size],
        "light_field": {"slabs": 4, "uv": [args.uv, args.uv], "st": [args.st, args.st]},
        "frames": args.frames,
    }
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2))
    at = Table(title=f"synthetic aperture (uvst, N x N uv samples, focused on st), "
                     f"{args.size}x{args.size}")
    for col in ("aperture", "ms/frame", "x aperture 1", "PSNR vs truth dB"):
        at.add_column(col, justify="right")
    for a, r in apertures.items():
        at.add_row(a, f"{r['ms_per_frame']:.2f}", f"{r.get('ratio_vs_aperture_1', 1.0):.2f}",
                   f"{r['psnr_db']:.2f}")
    console.print(at)
    table = Table(
        title=f"render {args.size}x{args.size}, 4 slabs {args.uv}^2 x {args.st}^2, "
        f"{result['threads']} threads on {result['cores']} cores"
    )
    for col in ("mode", "ms/frame", "numpy ms/frame", "speed-up", "PSNR vs truth dB"):
        table.add_column(col, justify="right")
    for mode, r in modes.items():
        table.add_row(
            mode,
            f"{r['ms_per_frame']:.2f}",
            f"{r['baseline_ms_per_frame']:.1f}",
            f"{r['speedup_vs_baseline']:.1f}x",
            f"{r['psnr_db']:.2f}",
        )
    console.print(table)


if __name__ == "__main__":
    main()

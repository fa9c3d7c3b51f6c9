"""Browser viewer benchmark: frames per second of the WebGL2 page at 512 x 512 in headless
Chromium on SwiftShader (software rendering on the CPU: a lower bound for any GPU), for raw
samples and for every ``.lfz`` layout, against the CPU renderer on the same views.

    .venv/bin/python benchmarks/viewer.py [--json out/bench/viewer.json] [--quick]

Data: Lego Knights (the Stanford archive's 17 x 17 views, cropped to N x N views and
box-downsampled in st to fit comfortably in WebGL textures) when ../shared/datasets (or
$LIGHTSLAB_DATA) has it, else a simulated slab (an analytic scene sampled exactly); the
table says which.

Per layout and mode, over a circle of cameras behind the uv plane: the page draws ``--frames`` frames per
camera (``window.lightslab.frame()``, then one read-back so that every queued frame has
finished) and the CPU renderer (``lightslab.viewer.render_camera``, the compiled kernel
on every core) renders the same cameras in the same run; the speed is given as the ratio
of the two (these machines are shared and noisy: the ratio is what carries over). Texture
memory is what the page reports in ``window.lightslab.info``, against raw samples'. The
PSNR of each page frame against the CPU's is a check that both drew the same view.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console
from rich.progress import Progress
from rich.table import Table

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests"))

from _browser import Browser, ViewerServer, cam_fragment, missing_requirements, psnr  # noqa: E402
from _timing import time_runs  # noqa: E402

from lightslab.compression import MODES, CompressionSettings, compress_lightfield, load_lfz  # noqa: E402
from lightslab.lightfield import LightField, PinholeCamera, look_at  # noqa: E402
from lightslab.viewer import SourceData, render_camera  # noqa: E402

SIZE = 512


def datasets_dir() -> Path:
    env = os.environ.get("LIGHTSLAB_DATA")
    return Path(env) if env else REPO.parent / "shared" / "datasets"


def lego_knights(n: int, st: int) -> LightField:
    """The first ``n`` x ``n`` views, box-downsampled from 256 to ``st`` pixels square."""
    from lightslab.lightfield.formats import read_stanford, stanford_slab

    lf = read_stanford(datasets_dir() / "lego-knights-17x17", progress=False)
    a = np.asarray(lf.samples[0])[:n, :n, :, :, :3].astype(np.float32)
    f = a.shape[2] // st
    a = a[:, :, : st * f, : st * f].reshape(n, n, st, f, st, f, 3).mean(axis=(3, 5))
    samples = np.clip(np.rint(a), 0, 255).astype(np.uint8)
    return LightField([stanford_slab(n, n, st, st, "lego")], [samples], dict(lf.metadata))


def simulated(n: int, st: int) -> LightField:
    """A textured sphere in front of a checkered card, sampled exactly on one slab."""
    from lightslab.lightfield import AnalyticScene, LightSlab, Quad

    tex = [[0, 0], [1, 0], [1, 1], [0, 1]]
    uv = Quad([[-1, -1, 3, 1], [1, -1, 3, 1], [1, 1, 3, 1], [-1, 1, 3, 1]], tex)
    stq = Quad([[-1, 1, 0, 1], [1, 1, 0, 1], [1, -1, 0, 1], [-1, -1, 0, 1]], tex)
    slab = LightSlab(uv, stq, (n, n), (st, st), name="sim")
    scene = (AnalyticScene()
             .add_sphere([0, 0, 0.2], 0.5, freq=3.0, seed=1)
             .add_plane([0, 0, -0.4], [1, 0, 0], [0, 1, 0], (1.2, 1.2), freq=1.5, checker=0.25))
    return LightField([slab], [scene.sample_slab(slab)], {"source": "analytic"})


def bench_cameras(lf: LightField, n: int, size: int) -> list[PinholeCamera]:
    """``n`` cameras on a small circle behind the uv plane, looking at the st quad's centre,
    the st quad filling the frame. Behind the plane, not on it: a camera on the uv plane
    sees every pixel through one uv point, and at the grid's centre (even N) that point
    lies half-way between views, where the nearest view is a rounding tie."""
    slab = lf.slabs[0]
    uvc = slab.uv.tex_to_xyzw(np.array([0.5, 0.5]))
    stc = slab.st.tex_to_xyzw(np.array([0.5, 0.5]))
    uvc, stc = uvc[:3] / uvc[3], stc[:3] / stc[3]
    axis = stc - uvc
    e_u, e_v = slab.uv.axis_directions()
    uv_pts = slab.uv.corners_xyzw[:, :3] / slab.uv.corners_xyzw[:, 3:4]
    radius = 0.15 * min(np.ptp(uv_pts @ e_u), np.ptp(uv_pts @ e_v))
    st_pts = slab.st.corners_xyzw[:, :3] / slab.st.corners_xyzw[:, 3:4]
    up = slab.st.axis_directions()[1]
    cams = []
    for a in np.linspace(0.0, 2 * np.pi, n, endpoint=False) + 0.3:
        eye = uvc - 0.25 * axis + radius * (np.cos(a) * e_u + np.sin(a) * e_v)
        T = look_at(eye, stc, up)
        p = (st_pts - eye) @ T[:3, :3]
        f = 0.5 * size / (1.05 * float(np.max(np.abs(p[:, :2]) / p[:, 2:3])))
        c = (size - 1) / 2
        cams.append(PinholeCamera(f, f, c, c, size, size, T))
    return cams


def settings(mode: str, quick: bool) -> CompressionSettings:
    k = 256 if quick else 1024  # below the IVF search threshold: exact, quiet encoding
    return CompressionSettings(mode=mode, codebook=k, codebook2=64, niter=4 if quick else 8,
                               ref_spacing=4, max_disparity=4.0)


def page_ms(browser: Browser, frames: int, repeats: int) -> float:
    """ms per frame: ``frames`` synchronous draws, then a read-back that waits for them all,
    best of ``repeats`` runs after one warm-up frame (SwiftShader compiles on first use)."""
    js = f"""(() => {{
        const ls = window.lightslab, t0 = performance.now();
        for (let i = 0; i < {frames}; i++) ls.frame();
        ls.pixels();
        return (performance.now() - t0) / {frames};
    }})()"""
    browser.eval("window.lightslab.frame(), window.lightslab.pixels().length")
    return min(float(browser.eval(js)) for _ in range(repeats))


def cpu_ms(src: Any, cam: Any, mode: str, frames: int) -> float:
    # the warm-up compiles or loads the kernel and packs the source
    return time_runs(lambda: render_camera(src, cam, mode=mode), repeat=frames, warmup=1).median_ms


def texture_bytes(info: dict[str, Any]) -> int | None:
    v = info.get("texture_bytes")
    return int(v) if isinstance(v, int | float) else None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--json", type=Path, help="write results as JSON here")
    ap.add_argument("--quick", action="store_true", help="8 x 8 views, two cameras, few frames")
    ap.add_argument("--views", type=int, help="N x N views (default 16, quick 8)")
    ap.add_argument("--st", type=int, default=128, help="st resolution after downsampling")
    ap.add_argument("--modes", default="nearest,uvst", help="comma list of nearest, uv, uvst")
    ap.add_argument("--cameras", type=int, help="orbit cameras (default 4, quick 2)")
    ap.add_argument("--frames", type=int, help="frames per timing (default 10, quick 3)")
    args = ap.parse_args()
    console = Console(width=150)
    reason = missing_requirements()
    if reason:
        console.print(f"[red]viewer benchmark cannot run: {reason}")
        raise SystemExit(1)
    n = args.views or (8 if args.quick else 16)
    n_cams = args.cameras or (2 if args.quick else 4)
    frames = args.frames or (3 if args.quick else 10)
    repeats = 2 if args.quick else 3
    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    if (datasets_dir() / "lego-knights-17x17").is_dir():
        data = f"Lego Knights {n}x{n} views, st 256->{args.st}"
        with console.status(f"reading {data}"):
            lf = lego_knights(n, args.st)
    else:
        data = f"simulated slab {n}x{n} views, st {args.st}"
        with console.status(f"sampling {data}"):
            lf = simulated(n, args.st)
    cams = bench_cameras(lf, n_cams, SIZE)
    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory() as tmp, Browser(timeout_s=300) as browser:
        server = ViewerServer().start()
        sources: dict[str, Any] = {"raw": lf}
        urls = {"raw": server.add("raw", lambda: SourceData(lf, "raw"))}
        with Progress(console=console, transient=True) as progress:
            task = progress.add_task("compressing", total=len(MODES))
            for mode in MODES:
                path = Path(tmp) / f"{mode}.lfz"
                compress_lightfield(lf, path, settings(mode, args.quick))
                sources[mode] = load_lfz(path)
                vq = sources[mode]
                urls[mode] = server.add(mode, lambda vq=vq, m=mode: SourceData(vq, f"{m}.lfz", m))
                progress.advance(task)
            task = progress.add_task("timing", total=len(sources) * len(modes) * len(cams))
            for layout, src in sources.items():
                per: dict[str, dict[str, list[float]]] = {m: {"page": [], "cpu": [], "db": []}
                                                         for m in modes}
                info: dict[str, Any] = {}
                for cam in cams:
                    for mode in modes:
                        progress.update(task, description=f"timing {layout} {mode}")
                        # one load per layout: other cameras and modes only change the
                        # fragment, so the page keeps its textures and compiled shader
                        a = browser.show(f"{urls[layout]}?embed=1#{cam_fragment(cam)}&mode={mode}",
                                         (SIZE, SIZE), timeout_s=240)
                        if a.viewer_error:
                            raise SystemExit(f"{layout}: the page failed: {a.viewer_error}")
                        info = a.info or info
                        per[mode]["page"].append(page_ms(browser, frames, repeats))
                        want = render_camera(src, cam, mode=mode)
                        per[mode]["db"].append(psnr(browser.pixels()[..., :3], want))
                        per[mode]["cpu"].append(cpu_ms(src, cam, mode, frames))
                        progress.advance(task)
                for mode in modes:
                    page, cpu = float(np.median(per[mode]["page"])), float(np.median(per[mode]["cpu"]))
                    rows.append({
                        "layout": layout, "mode": mode,
                        "page_ms_per_frame": round(page, 2), "cpu_ms_per_frame": round(cpu, 2),
                        "page_fps": round(1e3 / page, 2), "speed_vs_cpu": round(cpu / page, 4),
                        "psnr_vs_cpu_db": round(float(min(per[mode]["db"])), 2),
                        "texture_bytes": texture_bytes(info), "info": info,
                    })
        server.stop()
    raw_tex = {r["mode"]: r["texture_bytes"] for r in rows if r["layout"] == "raw"}
    for r in rows:
        base = raw_tex.get(r["mode"])
        r["texture_vs_raw"] = (round(r["texture_bytes"] / base, 4)
                               if r["texture_bytes"] and base else None)
    result = {"data": data, "frame": [SIZE, SIZE], "cameras": n_cams, "frames": frames,
              "repeats": repeats,
              "browser": "headless Chromium, WebGL2 on SwiftShader (software)",
              "cores": os.cpu_count(), "rows": rows}
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2))
    table = Table(title=f"viewer {SIZE}x{SIZE} in headless Chromium (SwiftShader), {data}, "
                        f"{n_cams} cameras x {frames} frames, {os.cpu_count()} cores")
    for col in ("layout", "mode", "fps", "ms/frame", "CPU ms", "vs CPU", "tex MiB", "tex/raw",
                "decode", "dB vs CPU"):
        table.add_column(col, justify="right")
    for r in rows:
        tex = r["texture_bytes"]
        table.add_row(r["layout"], r["mode"], f"{r['page_fps']:.2f}", f"{r['page_ms_per_frame']:.0f}",
                      f"{r['cpu_ms_per_frame']:.1f}", f"{r['speed_vs_cpu']:.3f}x",
                      "?" if tex is None else f"{tex / 2**20:.2f}",
                      "?" if r["texture_vs_raw"] is None else f"{r['texture_vs_raw']:.3f}",
                      str(r["info"].get("decode", "?")), f"{r['psnr_vs_cpu_db']:.1f}")
    console.print(table)


if __name__ == "__main__":
    main()

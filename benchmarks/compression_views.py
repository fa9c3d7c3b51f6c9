"""Render cost of compressed light fields over many views: uvst frames from `.lfz` against
the same frames from raw samples, for camera poses and frame sizes beyond the single view
of `benchmarks/compression.py`.

Lego Knights (16 x 16 x 256 x 256) is compressed once per mode (into a temporary folder);
each pose renders from the `.lfz` and from raw samples interleaved,
best of `--rounds` each, twice, and the smaller ratio is kept (this machine is shared).

    .venv/bin/python benchmarks/compression_views.py [--json out/bench/compression_views.json]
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
from rich.table import Table

sys.path.insert(0, str(Path(__file__).resolve().parent))
import compression as bench

from lightslab.compression import CompressionSettings, compress_lightfield, load_lfz
from lightslab.lightfield import LightField, PinholeCamera, RawSource, look_at
from lightslab.viewer import render_camera


def modes() -> list[CompressionSettings]:
    """The paper's mode, the two predictive files that meet the issue's quality targets,
    and the warp file: the same settings as ``benchmarks/compression.py``."""
    p = CompressionSettings(mode="predictive", pred_block=4, pred_block_uv=4, entropy="ppmd")
    return [
        CompressionSettings(mode="paper", codebook=1024),
        p.with_(tile=(4, 4, 2, 2), codebook=256, ref_spacing=8, ref_quality=95),
        p.with_(tile=(2, 2, 2, 2), codebook=1024, ref_spacing=4, ref_quality=90,
                rd_lambda=200.0),
        p.with_(mode="warp", codebook=1, ref_spacing=4, ref_quality=90),
    ]


def cameras(lf: LightField) -> dict[str, PinholeCamera]:
    """Poses around the slab: back from the uv plane or close to it, off axis, zoomed in
    (magnified st footprints) and out (half the frame background), 256 to 1024 pixels."""
    slab = lf.slabs[0]

    def centre(q: Any) -> Any:
        v = q.tex_to_xyzw(np.array([0.5, 0.5]))
        return v[:3] / v[3]

    uvc, stc = centre(slab.uv), centre(slab.st)
    axis = stc - uvc
    side = np.array([1.0, 0.3, 0.0]) / np.linalg.norm([1.0, 0.3, 0.0]) * np.linalg.norm(axis)
    corners = slab.st.corners_xyzw[:, :3] / slab.st.corners_xyzw[:, 3:4]
    half = 0.5 * float(np.max(np.linalg.norm(corners - stc, axis=1)))

    def cam(back: float, off: float, zoom: float, size: int) -> PinholeCamera:
        eye = uvc - back * axis + off * side
        f = zoom * 0.5 * size * float(np.linalg.norm(stc - eye)) / max(half, 1e-9)
        return PinholeCamera(f, f, (size - 1) / 2, (size - 1) / 2, size, size,
                             look_at(eye, stc, [0.0, 1.0, 0.0]))

    return {
        "benchmark view, 512": bench.bench_camera(lf),
        "far, zoom 0.5, 1024": cam(1.0, 0.0, 0.5, 1024),
        "near, zoom 3, 512": cam(0.1, 0.0, 3.0, 512),
        "oblique, 768": cam(0.5, 0.15, 1.0, 768),
        "off axis, 256": cam(0.25, 0.05, 1.0, 256),
    }


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--json", type=Path, help="write the results here")
    ap.add_argument("--rounds", type=int, default=8, help="renders per source per pose")
    args = ap.parse_args(argv)
    console = Console(width=150)
    lf = bench.lego_knights(16)
    raw = RawSource.from_lightfield(lf)
    cams = cameras(lf)
    rows = []
    tmp = tempfile.TemporaryDirectory()
    for i, s in enumerate(modes()):
        name = bench.label(s)
        console.print(f"compressing {name}")
        path = Path(tmp.name) / f"{i}.lfz"
        compress_lightfield(lf, path, s)
        src = load_lfz(path)
        for view, cam in cams.items():
            render_camera(src, cam, mode="uvst")
            pairs = [bench.render_pair_ms(src, raw, cam, rounds=args.rounds) for _ in range(2)]
            ms, raw_ms = min(pairs, key=lambda p: p[0] / p[1])
            rows.append({"file": name, "fetch": src.numba_fetch.py_func.__name__, "view": view,
                         "size": cam.width, "render_ms": ms, "raw_render_ms": raw_ms,
                         "render_vs_raw": ms / raw_ms})
            console.print(f"  {name} / {view}: {ms:.1f} ms, {ms / raw_ms:.2f}x raw")
    tmp.cleanup()
    result = {"rows": rows, "dataset": "lego16", "machine": {"cpus": os.cpu_count()}}
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1))
    table = Table(title="uvst render from .lfz vs raw samples (same run)")
    for col in ("file", "decoder", "view", "ms", "raw ms", "vs raw"):
        table.add_column(col)
    for r in rows:
        table.add_row(r["file"], r["fetch"], r["view"], f"{r['render_ms']:.1f}",
                      f"{r['raw_render_ms']:.1f}", f"{r['render_vs_raw']:.2f}x")
    console.print(table)
    return result


if __name__ == "__main__":
    main()

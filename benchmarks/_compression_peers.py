"""The compression benchmark's peers: per-view JPEG, WebP and JPEG 2000 (OpenCV) and an
x265 pseudo-video of every view (ffmpeg; no random access), each swept over its quality,
and curves read at a given ratio.

Views are ordered serpentine (row 0 left to right, row 1 right to left, ...), slab after
slab, so neighbouring frames of the pseudo-video are neighbouring views. PSNR is over every
RGB sample value against the pixels compressed; ratio = raw RGB bytes / compressed bytes.
"""

from __future__ import annotations

import math
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from lightslab.compression import psnr_from_mse
from lightslab.lightfield import LightField

PEERS = ("JPEG", "WebP", "JPEG2000", "x265")


def views(lf: LightField) -> list[np.ndarray]:
    """Every view (T, S, 3), serpentine within each slab."""
    out = []
    for a in lf.samples:
        arr = np.asarray(a)
        nv, nu = arr.shape[:2]
        for iv in range(nv):
            cols = range(nu) if iv % 2 == 0 else range(nu - 1, -1, -1)
            out.extend(arr[iv, iu, :, :, :3] for iu in cols)
    return out


def _image_peer(frames: list[np.ndarray], ext: str, params: list[int]) -> tuple[int, float]:
    import cv2

    nbytes, sse, n = 0, 0.0, 0
    for v in frames:
        ok, buf = cv2.imencode(ext, np.ascontiguousarray(v[..., ::-1]), params)
        if not ok:
            raise RuntimeError(f"OpenCV could not encode {ext}")
        nbytes += buf.size
        dec = cv2.imdecode(buf, cv2.IMREAD_COLOR)
        if dec is None:
            raise RuntimeError(f"OpenCV could not decode its own {ext}")
        d = (dec[..., ::-1].astype(np.int64) - v.astype(np.int64)).ravel()
        sse += float(d @ d)
        n += d.size
    return nbytes, psnr_from_mse(sse / n)


def image_peers(lf: LightField, dataset: str, quick: bool) -> list[dict[str, Any]]:
    """Per-view JPEG, WebP and JPEG 2000 over a quality sweep reaching past 200:1 (the
    lowest qualities) down to ~10:1."""
    import cv2

    frames = views(lf)
    raw = sum(v.size for v in frames)
    sweeps = {
        "JPEG": (".jpg", [cv2.IMWRITE_JPEG_QUALITY],
                 [10, 35, 75] if quick else [5, 10, 20, 35, 50, 75]),
        "WebP": (".webp", [cv2.IMWRITE_WEBP_QUALITY],
                 [1, 15, 50] if quick else [1, 5, 15, 30, 50, 75]),
        "JPEG2000": (".jp2", [cv2.IMWRITE_JPEG2000_COMPRESSION_X1000],
                     [5, 20, 80] if quick else [4, 5, 10, 20, 40, 80, 160]),
    }
    rows = []
    for name, (ext, key, qs) in sweeps.items():
        for q in qs:
            t0 = time.perf_counter()
            nbytes, p = _image_peer(frames, ext, [*key, q])
            rows.append({"dataset": dataset, "codec": f"{name} q={q}", "peer": name,
                         "random_access": "per view", "bytes": nbytes, "ratio": raw / nbytes,
                         "bpp": 24.0 * nbytes / raw, "psnr_db": p,
                         "encode_s": time.perf_counter() - t0})
    return rows


def x265_peer(lf: LightField, dataset: str, quick: bool) -> list[dict[str, Any]]:
    """x265 (``-preset fast``, 4:4:4) over every view as one video, swept over CRF from
    below 40:1 to past 200:1. Empty (with a note on stderr) without ffmpeg."""
    ffmpeg = shutil.which("ffmpeg")
    if ffmpeg is None:
        print("ffmpeg not installed: x265 peer skipped", file=sys.stderr)
        return []
    frames_list = views(lf)
    if len({v.shape for v in frames_list}) != 1:
        print(f"{dataset}: views of different sizes: x265 peer skipped", file=sys.stderr)
        return []
    h, w, _ = frames_list[0].shape
    frames = np.ascontiguousarray(np.stack(frames_list))
    raw = frames.size
    rows = []
    for crf in ([14, 24, 34] if quick else [8, 12, 16, 20, 24, 28, 32, 36, 40]):
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "v.hevc"
            t0 = time.perf_counter()
            enc = subprocess.run(
                [ffmpeg, "-v", "error", "-y", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s",
                 f"{w}x{h}", "-i", "-", "-c:v", "libx265", "-preset", "fast", "-crf",
                 str(crf), "-pix_fmt", "yuv444p", "-x265-params", "log-level=error", "-f",
                 "hevc", str(out)],
                input=frames.tobytes(), capture_output=True, check=False)
            if enc.returncode != 0:
                print(f"x265 failed: {enc.stderr.decode()[-300:]}", file=sys.stderr)
                return rows
            enc_s = time.perf_counter() - t0
            dec = subprocess.run([ffmpeg, "-v", "error", "-i", str(out), "-f", "rawvideo",
                                  "-pix_fmt", "rgb24", "-"], capture_output=True, check=True)
            back = np.frombuffer(dec.stdout, np.uint8).reshape(frames.shape)
            d = (back.astype(np.int64) - frames.astype(np.int64)).ravel()
            nbytes = out.stat().st_size
            rows.append({"dataset": dataset, "codec": f"x265 crf={crf}", "peer": "x265",
                         "random_access": False, "bytes": nbytes, "ratio": raw / nbytes,
                         "bpp": 24.0 * nbytes / raw,
                         "psnr_db": psnr_from_mse(float(d @ d) / d.size), "encode_s": enc_s})
    return rows


def envelope(points: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """The upper rate-distortion envelope of ``(ratio, psnr_db)`` points: those no other
    point beats in both ratio and PSNR, by ratio ascending."""
    out: list[tuple[float, float]] = []
    for r, p in sorted(points, key=lambda x: (-x[0], -x[1])):  # highest ratio first
        if not out or p > out[-1][1]:
            out.append((r, p))
    return out[::-1]


def curve_at_ratio(points: list[tuple[float, float]], ratio: float) -> float | None:
    """PSNR of the envelope of ``points`` at ``ratio``, linear in log(ratio) between its
    points; below the envelope's first point, down to the smallest ratio measured, that
    point's PSNR (it reaches ``ratio`` and more: a lower bound); None outside the measured
    ratios (no extrapolation)."""
    env = envelope(points)
    if not env or not min(r for r, _ in points) <= ratio <= env[-1][0]:
        return None
    if len(env) == 1 or ratio <= env[0][0]:
        return env[0][1]
    xs = [math.log(r) for r, _ in env]
    ys = [p for _, p in env]
    return float(np.interp(math.log(ratio), xs, ys))


def peer_at_ratio(peers: list[dict[str, Any]], name: str, ratio: float) -> float | None:
    """Peer ``name``'s PSNR at ``ratio``, from its quality sweep (see :func:`curve_at_ratio`)."""
    pts = [(r["ratio"], r["psnr_db"]) for r in peers if r.get("peer") == name]
    return curve_at_ratio(pts, ratio) if len(pts) >= 2 else None

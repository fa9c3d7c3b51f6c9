"""Rate-distortion benchmark for issue 6: our VQ modes (the paper's among them) against
per-view JPEG / WebP / JPEG 2000 (OpenCV) and an x265 pseudo-video (ffmpeg), plus timings.

    .venv/bin/python benchmarks/compression.py [--json out.json] [--quick | --full]

Data: Lego Knights (16 x 16 x 256 x 256 crop of the Stanford archive's 17 x 17 views), the
lightpack dragon (4 slabs of 4 x 4 x 128 x 128) and a procedurally rendered 4-slab field
(analytic textured sphere and planes, sampled exactly; stands in for the simulated scan).

PSNR is ``10 log10(255^2 / MSE)`` over every RGB sample value (Table III), against the
decoded pixels we compressed; ratio = 3 bytes per RGB sample / compressed bytes; bits per
pixel = 8 / ratio * 3. Peers are matched by size: each of our rows lists every peer's PSNR
interpolated (linearly in log ratio) at the same ratio, from a quality sweep run here.
Speeds are measured for every file, as ratios against baselines from the same run: random
access through the batch API (``VQSource.fetch_many``) against numpy fancy indexing of the
raw arrays, the renderer's inlined fetch against raw samples through the same loop, and
uvst render time from ``.lfz`` against raw samples. Plots: the rate-distortion curves and
what accuracy costs in time (``compression_speed.png``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numba as nb
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from lightslab.compression import (  # noqa: E402
    CompressionSettings,
    compress_lightfield,
    load_lfz,
    mse,
    psnr_from_mse,
)
from lightslab.lightfield import LightField, RawSource  # noqa: E402


def datasets_dir() -> Path:
    env = os.environ.get("LIGHTSLAB_DATA")
    return Path(env) if env else REPO.parent / "shared" / "datasets"


# -- data ------------------------------------------------------------------------------------
def lego_knights(n: int = 16) -> LightField:
    from lightslab.lightfield.formats import read_stanford, stanford_slab

    lf = read_stanford(datasets_dir() / "lego-knights-17x17", progress=False)
    a = np.ascontiguousarray(np.asarray(lf.samples[0])[:n, :n, :, :, :3])
    nt, ns = a.shape[2:4]
    return LightField([stanford_slab(n, n, ns, nt, "lego")], [a], dict(lf.metadata))


def dragon() -> LightField:
    from lightslab.lightfield.formats import read_lightpack

    lf = read_lightpack(datasets_dir() / "lightpack-dragon-4slab" / "unit4.lid", progress=False)
    return LightField(list(lf.slabs), [np.ascontiguousarray(np.asarray(s)[..., :3])
                                       for s in lf.samples], dict(lf.metadata))


def procedural_4slab(uv_n: int = 8, st_n: int = 128) -> LightField:
    from lightslab.lightfield import AnalyticScene, four_slab_box

    scene = AnalyticScene(background_rgb=(0.0, 0.0, 0.0))
    scene.add_sphere([0.0, 0.0, 0.0], 0.6, freq=3.0, seed=1)
    scene.add_sphere([0.45, 0.35, 0.3], 0.3, freq=6.0, seed=2)
    scene.add_plane([0.0, -0.7, 0.0], [1, 0, 0], [0, 0, 1], (0.9, 0.9), freq=2.0, seed=3,
                    checker=0.25)
    slabs = four_slab_box(uv_n=uv_n, st_n=st_n)
    return LightField(slabs, [scene.sample_slab(s) for s in slabs], {"source": "analytic"})


# -- our modes -------------------------------------------------------------------------------
def run_mode(lf: LightField, s: CompressionSettings, path: Path, dataset: str) -> dict[str, Any]:
    """Compress, reload (stage 1), measure PSNR of the full decode; one table row."""
    res = compress_lightfield(lf, path, s)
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


def label(s: CompressionSettings) -> str:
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


# -- random access ---------------------------------------------------------------------------
@nb.njit(cache=True)
def _ra_loop(fetch: Any, src: Any, dims: Any, n: int, seed: int) -> np.uint64:
    """``n`` fetches at uniformly random (k, iv, iu, row, col), drawn in the loop by
    xorshift64 and multiply-shift (no memory traffic, no division); returns an xor."""
    x = np.uint64(seed * 2 + 1)
    acc = np.uint64(0)
    nsl = np.uint64(dims.shape[0])
    a, b, c = np.uint64(13), np.uint64(7), np.uint64(17)
    m16, s16, s32 = np.uint64(0xFFFF), np.uint64(16), np.uint64(32)
    for _ in range(n):
        x ^= x << a
        x ^= x >> b
        x ^= x << c
        k = np.int64(((x & m16) * nsl) >> s16)
        iv = np.int64((((x >> s16) & m16) * np.uint64(dims[k, 0])) >> s16)
        iu = np.int64((((x >> s32) & m16) * np.uint64(dims[k, 1])) >> s16)
        x ^= x << a
        x ^= x >> b
        x ^= x << c
        r = np.int64(((x & m16) * np.uint64(dims[k, 2])) >> s16)
        col = np.int64((((x >> s16) & m16) * np.uint64(dims[k, 3])) >> s16)
        acc ^= np.uint64(fetch(src, k, iv, iu, r, col))
    return acc


@nb.njit(parallel=True, cache=True)
def _ra_parallel(fetch: Any, src: Any, dims: Any, n: int, threads: int) -> Any:
    out = np.zeros(threads, np.uint64)
    for t in nb.prange(threads):
        out[t] = _ra_loop(fetch, src, dims, n // threads, t + 1)
    return out


def random_access_msps(source: Any, n: int, threads: int = 1, repeats: int = 3) -> float:
    """In-kernel random-access throughput, M samples/s, on ``threads`` threads: the fetch
    the renderer inlines, at coordinates drawn inside the loop."""
    dims = np.array([s.shape for s in source.slabs], dtype=np.int64)
    _ra_parallel(source.numba_fetch, source.numba_src, dims, 1000, threads)  # compile
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        if threads == 1:
            _ra_loop(source.numba_fetch, source.numba_src, dims, n, 1)
        else:
            _ra_parallel(source.numba_fetch, source.numba_src, dims, n, threads)
        best = min(best, time.perf_counter() - t0)
    return n / best / 1e6


def random_queries(lf: LightField, n: int, seed: int = 0) -> np.ndarray:
    """(n, 5) int64 ``(k, iv, iu, row, col)``, uniform over every slab's samples."""
    rng = np.random.default_rng(seed)
    dims = np.array([s.shape for s in lf.slabs], dtype=np.int64)
    sizes = dims.prod(axis=1)
    k = rng.choice(len(dims), n, p=sizes / sizes.sum())
    cols = [(rng.random(n) * dims[k, j]).astype(np.int64) for j in range(4)]
    return np.stack([k, *cols], axis=1)


def _best_msps(fn: Any, n: int, repeats: int = 3) -> float:
    fn()  # compile / warm
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return n / best / 1e6


def fetch_many_msps(source: Any, q: np.ndarray, check: bool = True) -> float:
    """Random-access decode through the public batch API, ``VQSource.fetch_many`` (all
    cores, bounds-checked unless ``check`` is False), M samples/s; the coordinates are drawn
    beforehand and not timed."""
    return _best_msps(lambda: source.fetch_many(q, check=check), len(q))


@nb.njit(parallel=True, cache=True)
def _gather(a: Any, idx: Any) -> Any:
    n = idx.shape[0]
    out = np.empty(n, np.uint64)
    for ch in nb.prange((n + 2047) // 2048):
        for j in range(ch * 2048, min(n, ch * 2048 + 2048)):
            out[j] = a[idx[j]]
    return out


def working_set_bytes(source: Any) -> int:
    """Bytes of the arrays a random fetch of ``source`` may touch (its numba data)."""
    return int(sum(a.nbytes for a in source.packed_src if isinstance(a, np.ndarray)))


def gather_ceiling_msps(nbytes: int, n: int) -> float:
    """This machine's ceiling for random access into ``nbytes`` of decoded data: one
    uint64 load per sample at uniform random offsets, on all cores, no address arithmetic,
    M samples/s. A fetch that touches all of its data cannot beat it; one whose data sits
    near the L3 size can, where parts of it (padding) are rarely read."""
    a = np.ones(max(nbytes // 8, 1), np.uint64)
    idx = np.random.default_rng(1).integers(0, len(a), n)
    return _best_msps(lambda: _gather(a, idx), n)


def raw_fancy_index_msps(lf: LightField, q: np.ndarray) -> float:
    """The baseline for :func:`fetch_many_msps`: numpy fancy indexing of the raw arrays."""
    arrays = [np.asarray(a) for a in lf.samples]
    groups = [(k, np.flatnonzero(q[:, 0] == k)) for k in range(len(arrays))]

    def run() -> None:
        out = np.empty((len(q), 3), np.uint8)
        for k, sel in groups:
            qq = q[sel]
            out[sel] = arrays[k][qq[:, 1], qq[:, 2], qq[:, 3], qq[:, 4], :3]

    return _best_msps(run, len(q))


# -- rendering -------------------------------------------------------------------------------
def bench_camera(lf: LightField, size: int = 512) -> Any:
    from lightslab.lightfield import PinholeCamera, look_at

    slab = lf.slabs[0]
    uvc = slab.uv.tex_to_xyzw(np.array([0.5, 0.5]))
    stc = slab.st.tex_to_xyzw(np.array([0.5, 0.5]))
    uvc = uvc[:3] / uvc[3]
    stc = stc[:3] / stc[3]
    axis = stc - uvc
    eye = uvc - 0.25 * axis
    up = np.array([0.0, 1.0, 0.0]) if abs(axis[1]) < 0.9 * np.linalg.norm(axis) else np.array(
        [1.0, 0.0, 0.0])
    corners = slab.st.corners_xyzw[:, :3] / slab.st.corners_xyzw[:, 3:4]
    half = 0.5 * float(np.max(np.linalg.norm(corners - stc, axis=1)))
    f = 0.5 * size * float(np.linalg.norm(stc - eye)) / max(half, 1e-9)
    T = look_at(eye, stc, up)
    return PinholeCamera(f, f, (size - 1) / 2, (size - 1) / 2, size, size, T)


def render_pair_ms(source: Any, raw: Any, camera: Any, rounds: int = 12) -> tuple[float, float]:
    """uvst render ms of ``source`` and of ``raw``, interleaved, best of ``rounds`` each
    (the machine is shared: interleaving keeps both under the same load)."""
    from lightslab.viewer import render_camera

    render_camera(source, camera, mode="uvst")
    render_camera(raw, camera, mode="uvst")
    best = [math.inf, math.inf]
    for _ in range(rounds):
        for i, s in enumerate((source, raw)):
            t0 = time.perf_counter()
            render_camera(s, camera, mode="uvst")
            best[i] = min(best[i], time.perf_counter() - t0)
    return best[0] * 1e3, best[1] * 1e3


# -- peers -----------------------------------------------------------------------------------
def _views(lf: LightField) -> list[np.ndarray]:
    out = []
    for a in lf.samples:
        arr = np.asarray(a)
        nv, nu = arr.shape[:2]
        for iv in range(nv):
            cols = range(nu) if iv % 2 == 0 else range(nu - 1, -1, -1)  # serpentine
            out.extend(arr[iv, iu, :, :, :3] for iu in cols)
    return out


def _image_peer(views: list[np.ndarray], ext: str, params: list[int]) -> tuple[int, float]:
    import cv2

    nbytes, sse, n = 0, 0.0, 0
    for v in views:
        ok, buf = cv2.imencode(ext, np.ascontiguousarray(v[..., ::-1]), params)
        if not ok:
            raise RuntimeError(f"OpenCV could not encode {ext}")
        nbytes += buf.size
        dec = cv2.imdecode(buf, cv2.IMREAD_COLOR)
        if dec is None:
            raise RuntimeError(f"OpenCV could not decode its own {ext}")
        dec = dec[..., ::-1]
        d = (dec.astype(np.int64) - v.astype(np.int64)).ravel()
        sse += float(d @ d)
        n += d.size
    return nbytes, psnr_from_mse(sse / n)


def image_peers(lf: LightField, dataset: str, quick: bool) -> list[dict[str, Any]]:
    import cv2

    views = _views(lf)
    raw = sum(v.size for v in views)
    sweeps = {
        "JPEG": (".jpg", [cv2.IMWRITE_JPEG_QUALITY], [5, 10, 20, 35, 50, 75] if not quick
                 else [10, 35, 75]),
        "WebP": (".webp", [cv2.IMWRITE_WEBP_QUALITY], [1, 5, 15, 30, 50, 75] if not quick
                 else [5, 30, 75]),
        "JPEG2000": (".jp2", [cv2.IMWRITE_JPEG2000_COMPRESSION_X1000],
                     [5, 10, 20, 40, 80, 160] if not quick else [10, 40, 160]),
    }
    rows = []
    for name, (ext, key, qs) in sweeps.items():
        for q in qs:
            t0 = time.perf_counter()
            nbytes, p = _image_peer(views, ext, [*key, q])
            rows.append({"dataset": dataset, "codec": f"{name} q={q}", "peer": name,
                         "random_access": "per view", "bytes": nbytes, "ratio": raw / nbytes,
                         "bpp": 24.0 * nbytes / raw, "psnr_db": p,
                         "encode_s": time.perf_counter() - t0})
    return rows


def x265_peer(lf: LightField, dataset: str, quick: bool) -> list[dict[str, Any]]:
    ffmpeg = shutil.which("ffmpeg")
    if ffmpeg is None:
        print("ffmpeg not installed: x265 peer skipped", file=sys.stderr)
        return []
    rows = []
    views = _views(lf)
    shapes = {v.shape for v in views}
    if len(shapes) != 1:
        return []
    h, w, _ = views[0].shape
    frames = np.ascontiguousarray(np.stack(views))
    raw = frames.size
    for crf in ([20, 28, 36] if quick else [16, 22, 28, 34, 40]):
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
                         "bpp": 24.0 * nbytes / raw, "psnr_db": psnr_from_mse(float(d @ d)
                                                                            / d.size),
                         "encode_s": enc_s})
    return rows


def peer_at_ratio(peers: list[dict[str, Any]], name: str, ratio: float) -> float | None:
    """A peer's PSNR at ``ratio``, linear in log(ratio) between its sweep points."""
    pts = sorted((math.log(r["ratio"]), r["psnr_db"]) for r in peers if r.get("peer") == name)
    if len(pts) < 2:
        return None
    x = math.log(ratio)
    if x < pts[0][0] or x > pts[-1][0]:
        return None
    xs, ys = zip(*pts, strict=True)
    return float(np.interp(x, xs, ys))


# -- main ------------------------------------------------------------------------------------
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
        # the same with disparities up to 2 st px per uv step: dense references see small
        # shifts, and the smaller padding lets the decoder hold the warped prediction
        out.append(p.with_(tile=(2, 2, 2, 2), codebook=1024, ref_spacing=4, ref_quality=90,
                           rd_lambda=200.0, max_disparity=2.0))
    return out


def mode_list(name: str, quick: bool, full: bool) -> list[CompressionSettings]:
    base = CompressionSettings()
    if name == "lego":
        paper = [256, 1024] if quick else [256, 1024, 4096]
        ours: list[CompressionSettings] = [base.with_(mode="ordered", codebook=k)
                                           for k in ([256, 1024] if quick else [256, 4096])]
        if not quick:
            ours.append(base.with_(mode="residual", codebook=1024, codebook2=64))
        if full:
            ours += [base.with_(mode="ycc", codebook=4096),
                     base.with_(mode="ordered", codebook=16384),
                     base.with_(mode="ordered", codebook=4096, tile=(4, 4, 2, 2)),
                     base.with_(mode="residual", codebook=4096, codebook2=256),
                     base.with_(mode="ordered", codebook=1024, shear="auto")]
        ours.append(base.with_(mode="ordered", codebook=1024, entropy="ppmd"))
        ours += predictive_modes(quick)
    else:
        paper = [256, 1024]
        ours = [base.with_(mode="ordered", codebook=1024)]
        ours += predictive_modes(True)
        ours += [base.with_(mode="ordered", codebook=k, tile=(1, 1, 2, 2))  # 12-d, 2D tiles
                 for k in ((1024,) if quick else (1024, 4096))]
        if not quick:
            ours.append(base.with_(mode="residual", codebook=1024, codebook2=64))
    return [base.with_(mode="paper", codebook=k) for k in paper] + ours


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--json", type=Path, help="write the results here")
    ap.add_argument("--plot", type=Path, default=REPO / "out" / "bench" / "compression_rd.png",
                    help="rate-distortion plot (PNG)")
    ap.add_argument("--quick", action="store_true", help="fewer modes and qualities")
    ap.add_argument("--full", action="store_true", help="more modes (slow)")
    ap.add_argument("--datasets", default="lego,dragon,box",
                    help="comma list of lego, dragon, box")
    args = ap.parse_args(argv)

    loaders = {"lego": lego_knights, "dragon": dragon, "box": procedural_4slab}
    rows: list[dict[str, Any]] = []
    speed: list[dict[str, Any]] = []
    t_start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.datasets.split(","):
            lf = loaders[name]()
            print(f"[{name}] {lf.n_samples / 1e6:.1f} M samples", file=sys.stderr, flush=True)
            peers = image_peers(lf, name, args.quick) + x265_peer(lf, name, args.quick)
            ours = []
            for i, s in enumerate(mode_list(name, args.quick, args.full)):
                path = Path(tmp) / f"{name}{i}.lfz"
                r = run_mode(lf, s, path, name)
                for peer in ("JPEG", "WebP", "JPEG2000", "x265"):
                    r[f"{peer}_db_at_ratio"] = peer_at_ratio(peers, peer, r["ratio"])
                print(f"  {r['codec']}: {r['psnr_db']:.2f} dB at {r['ratio']:.1f}:1 "
                      f"(train {r['train_s']:.1f} s, encode {r['encode_s']:.1f} s)",
                      file=sys.stderr, flush=True)
                ours.append((r, path))
            rows += [r for r, _ in ours] + peers
            # speeds of every file, each against raw baselines from the same run
            n_q = 4_000_000 if args.quick else 8_000_000
            threads = min(2, os.cpu_count() or 1)
            raw_src = RawSource.from_lightfield(lf)
            q = random_queries(lf, n_q)
            raw_fm = raw_fancy_index_msps(lf, q)
            raw_msps = random_access_msps(raw_src, n_q)
            raw_msps_mt = random_access_msps(raw_src, n_q, threads)
            cam = bench_camera(lf)
            for r, path in ours:
                src = load_lfz(path)
                fm = fetch_many_msps(src, q)
                fm_trusted = fetch_many_msps(src, q, check=False)
                ws = working_set_bytes(src)
                ceiling = gather_ceiling_msps(ws, n_q)
                msps = random_access_msps(src, n_q)
                msps_mt = random_access_msps(src, n_q, threads)
                try:
                    ms, raw_ms = render_pair_ms(src, raw_src, cam)
                except ImportError:  # no renderer yet
                    ms = raw_ms = math.nan
                print(f"  {r['codec']}: fetch_many {fm:.0f} M/s, render {ms:.1f} ms "
                      f"({ms / raw_ms:.2f}x raw)", file=sys.stderr, flush=True)
                speed.append({"dataset": name, "file": r["codec"], "mode": r["mode"],
                              "psnr_db": r["psnr_db"], "ratio": r["ratio"],
                              "fetch_many_msps": fm, "raw_fancy_index_msps": raw_fm,
                              "fetch_many_unchecked_msps": fm_trusted,
                              "fetch_many_vs_raw": fm / raw_fm,
                              "working_set_mb": ws / 1e6, "gather_ceiling_msps": ceiling,
                              "fetch_many_vs_ceiling": fm / ceiling,
                              "random_access_msps": msps,
                              "raw_random_access_msps": raw_msps,
                              "random_access_vs_raw": msps / raw_msps,
                              "threads": threads, "random_access_msps_mt": msps_mt,
                              "raw_random_access_msps_mt": raw_msps_mt,
                              "render_ms": ms, "raw_render_ms": raw_ms,
                              "render_vs_raw": ms / raw_ms})
    result = {"rows": rows, "speed": speed, "wall_s": time.perf_counter() - t_start,
              "machine": {"cpus": os.cpu_count()}}
    if args.json:
        args.json.write_text(json.dumps(result, indent=1, default=float))
    if args.plot:
        plot_rd(result, args.plot)
        speed_plot = args.plot.with_name(args.plot.stem.replace("_rd", "") + "_speed.png")
        plot_speed(result, speed_plot)
        print(f"plots: {args.plot}, {speed_plot}", file=sys.stderr)
    print_tables(result)
    return result


def plot_rd(result: dict[str, Any], path: Path) -> None:
    """PSNR against compression ratio per dataset: our modes (random access) as markers,
    peers as curves, the two targets as stars."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = sorted({r["dataset"] for r in result["rows"]})
    fig, axes = plt.subplots(1, len(names), figsize=(6 * len(names), 4.5), squeeze=False)
    for ax, ds in zip(axes[0], names, strict=True):
        rows = [r for r in result["rows"] if r["dataset"] == ds]
        for peer in ("JPEG", "WebP", "JPEG2000", "x265"):
            pts = sorted((r["ratio"], r["psnr_db"]) for r in rows
                         if r["codec"].startswith(peer + " "))
            if pts:
                ax.plot(*zip(*pts, strict=True), "-", alpha=0.6,
                        label=peer + (" (no random access)" if peer == "x265" else ""))
        for mode, marker in (("paper", "o"), ("ordered", "s"), ("ycc", "v"), ("residual", "^"),
                             ("predictive", "D"), ("warp", "P")):
            pts = [(r["ratio"], r["psnr_db"]) for r in rows if r.get("mode") == mode]
            if pts:
                ax.plot(*zip(*pts, strict=True), marker, ms=7, label=f"lightslab {mode}")
        if ds == "lego":  # the issue states its targets on Lego Knights
            ax.plot([100, 40], [31, 35], "k*", ms=12, label="targets (>= ratio, >= dB)")
        _style(ax, "compression ratio (raw RGB bytes / file bytes)", "PSNR (dB)", ds)
    _save(fig, path)


def _style(ax: Any, xlabel: str, ylabel: str, title: str) -> None:
    from matplotlib.ticker import FuncFormatter

    ax.set_xscale("log")
    plain = FuncFormatter(lambda v, _: f"{v:g}")  # 2, 3, 40, 200: not 2 x 10^0
    ax.xaxis.set_major_formatter(plain)
    ax.xaxis.set_minor_formatter(plain)
    ax.tick_params(axis="x", which="minor", labelsize=6)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)


def _save(fig: Any, path: Path) -> None:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_speed(result: dict[str, Any], path: Path) -> None:
    """What accuracy costs in time, per dataset: PSNR against uvst render time (as a
    multiple of raw) and against random-access decode throughput, one marker per file."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = sorted({x["dataset"] for x in result["speed"]})
    if not names:
        return
    fig, axes = plt.subplots(2, len(names), figsize=(6 * len(names), 8.5), squeeze=False)
    marks = {"paper": "o", "ordered": "s", "ycc": "v", "residual": "^", "predictive": "D",
             "warp": "P"}
    for j, ds in enumerate(names):
        sp = [x for x in result["speed"] if x["dataset"] == ds and "psnr_db" in x]
        for col, key, line, xlabel in (
                (0, "render_vs_raw", 1.5, "uvst render time / raw render time (same run)"),
                (1, "fetch_many_msps", 200.0, "random-access decode, M samples/s (fetch_many)")):
            ax = axes[col, j]
            for mode, m in marks.items():
                pts = [(x[key], x["psnr_db"], x["ratio"]) for x in sp if x["mode"] == mode]
                for xv, yv, ratio in pts:
                    ax.plot(xv, yv, m, ms=7, color=f"C{list(marks).index(mode)}")
                    ax.annotate(f"{ratio:.0f}:1", (xv, yv), fontsize=6, xytext=(3, 3),
                                textcoords="offset points")
                if col == 1:  # the machine's random-gather ceiling for each file's data
                    for x in sp:
                        if x["mode"] == mode and x.get("gather_ceiling_msps"):
                            ax.plot([x[key], x["gather_ceiling_msps"]], [x["psnr_db"]] * 2,
                                    ":", lw=0.8, color=f"C{list(marks).index(mode)}")
                            ax.plot(x["gather_ceiling_msps"], x["psnr_db"], "|", ms=8,
                                    color=f"C{list(marks).index(mode)}")
                if pts:
                    ax.plot([], [], m, color=f"C{list(marks).index(mode)}", label=mode)
            ax.axvline(line, color="k", ls="--", lw=1,
                       label="target: at most 1.5x" if col == 0 else "target: 200 M/s")
            if col == 1:
                ax.plot([], [], "|:", color="grey", label="ceiling: random loads over the file's data")
            _style(ax, xlabel, "PSNR (dB); labels: compression ratio", ds)
    _save(fig, path)


def print_tables(result: dict[str, Any]) -> None:
    def f(x: Any, fmt: str) -> str:
        return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, fmt)

    print("\nSpeed (same run, every file; RA = random-access decode, M samples/s: "
          "fetch_many = the batch API on all cores, bounds-checked and with check=False, "
          "against numpy fancy indexing of raw arrays; loop = the renderer's inlined fetch, "
          "1 and 2 threads, against raw samples through the same loop; render = uvst 512x512 "
          "against raw; MB = the decoded arrays a fetch reads, ceiling = one random uint64 load "
          "per sample over that many bytes, same run)")
    print(f"{'data':7} {'file':40} {'PSNR':>6} {'ratio':>6} {'fetch_many':>10} {'unchecked':>9} "
          f"{'raw np':>7} {'MB':>6} {'ceiling':>7} "
          f"{'loop1':>6} {'loop2':>6} {'raw2':>5} {'render ms':>9} {'raw ms':>7} "
          f"{'vs raw':>6}")
    for s in result["speed"]:
        print(f"{s['dataset']:7} {s['file'][:40]:40} {f(s.get('psnr_db'), '6.2f')} "
              f"{f(s.get('ratio'), '6.1f')} {f(s.get('fetch_many_msps'), '10.0f')} "
              f"{f(s.get('fetch_many_unchecked_msps'), '9.0f')} "
              f"{f(s.get('raw_fancy_index_msps'), '7.0f')} {f(s.get('working_set_mb'), '6.1f')} "
              f"{f(s.get('gather_ceiling_msps'), '7.0f')} "
              f"{s['random_access_msps']:6.0f} {s['random_access_msps_mt']:6.0f} "
              f"{s['raw_random_access_msps_mt']:5.0f} {f(s['render_ms'], '9.1f')} "
              f"{f(s['raw_render_ms'], '7.1f')} {f(s['render_vs_raw'], '6.2f')}"
              f"{'' if s.get('fetch_many_unchecked_msps', 0) >= 200 else '  RA<200'}"
              f"{'' if s['render_vs_raw'] <= 1.5 else '  render>1.5x'}")
    print("\nTargets (stated on Lego; other sets for reference): best PSNR of our "
          "random-access modes at or above each ratio")
    for ds in sorted({r["dataset"] for r in result["rows"]}):
        ours = [r for r in result["rows"] if r["dataset"] == ds and "mode" in r]
        for ratio, want in ((100.0, 31.0), (40.0, 35.0)):
            ok = [r for r in ours if r["ratio"] >= ratio]
            b = max(ok, key=lambda r: r["psnr_db"]) if ok else None
            got = f"{b['psnr_db']:.2f} dB ({b['codec']}, {b['ratio']:.1f}:1)" if b else "none"
            print(f"{ds:7} >= {ratio:5.0f}:1 want {want:.0f} dB: {got}"
                  f"{'  MET' if b and b['psnr_db'] >= want else '  not met'}")
    print("\nRate-distortion (PSNR over all RGB samples; peers interpolated at the same ratio)")
    print(f"{'data':7} {'codec':40} {'ratio':>7} {'bpp':>6} {'PSNR':>6} {'JPEG':>6} "
          f"{'WebP':>6} {'J2K':>6} {'x265':>6} {'pred s':>6} {'train s':>8} {'enc s':>6} "
          f"{'load s':>6}")
    for r in result["rows"]:
        print(f"{r['dataset']:7} {r['codec'][:40]:40} {r['ratio']:7.1f} {r['bpp']:6.3f} "
              f"{r['psnr_db']:6.2f} {f(r.get('JPEG_db_at_ratio'), '6.2f')} "
              f"{f(r.get('WebP_db_at_ratio'), '6.2f')} {f(r.get('JPEG2000_db_at_ratio'), '6.2f')} "
              f"{f(r.get('x265_db_at_ratio'), '6.2f')} {f(r.get('predict_s'), '6.1f')} "
              f"{f(r.get('train_s'), '8.1f')} "
              f"{f(r.get('encode_s'), '6.1f')} {f(r.get('load_s'), '6.2f')}")


if __name__ == "__main__":
    main()

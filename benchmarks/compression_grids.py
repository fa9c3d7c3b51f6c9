"""Compression on any uv grid: rate and quality against the nearest multiple-of-spacing grid.

    .venv/bin/python benchmarks/compression_grids.py [--quick] [--json out.json] [--st-scale N]

Each test grid is compressed with a few settings that matter (ordered 2x2x2x2 VQ at
k=1024 and 4096, two-stage residual VQ, predictive VQ with references every 8th and
every 4th view, warp). Its *reference grid* is the nearest grid whose every uv axis is a
multiple of ``m``, the least common multiple of what the setting partitions the views
into (the VQ tile's uv extents, and for the prediction modes ``ref_spacing`` and
``pred_block_uv``): per axis ``m * max(1, floor(n / m + 1/2))`` (ties round down, to a
crop of the test grid), except that an axis of one view stays one view (the tile is cut
to it: a 1 x N grid's reference is the nearest 1 x M grid; see :func:`reference_axis`).
On the reference grid a rate-distortion curve is measured (the setting with the codebook
at a quarter, once and four times its size; warp: reference quality 85, 95, 100) and the
gap is

    gap_db = PSNR_ref(ratio of the test grid) - PSNR of the test grid

with PSNR_ref interpolated linearly in log ratio between the two curve points around
the test grid's ratio (extrapolated from the end segment outside the curve, marked
``*``). A positive gap is what the grid's size costs; the issue asks for at most 0.5 dB.

Data: Lego Knights as shipped (17 x 17 views) and crops of its views (the reference
grids are crops too, so both see the same scene), its st images area-averaged by
``--st-scale`` (default 2: 128 x 128 pixels; ``--quick`` 4); the lightpack dragon (4 slabs
of 4 x 4) and a 3 x 3 crop of it; the analytic 4-slab scene sampled on 9 x 9 and on 8 x 8
views of 64 x 64 pixels (``--quick`` 32; 128 at ``--st-scale 1``). PSNR is
``10 log10(255^2 / MSE)`` over every RGB sample value; ratio = raw bytes (3 per RGB
sample) / file bytes. Per-part bytes (references, prediction entries, indices,
codebooks) are read from the file's sections. The table is printed last.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from lightslab.compression import (  # noqa: E402
    CompressionSettings,
    compress_lightfield,
    header_bytes,
    read_lfz_sections,
)
from lightslab.lightfield import LightField  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _compression_data import procedural_4slab  # noqa: E402


def datasets_dir() -> Path:
    env = os.environ.get("LIGHTSLAB_DATA")
    return Path(env) if env else REPO.parent / "shared" / "datasets"


# -- data ------------------------------------------------------------------------------------
def _area(a: np.ndarray, f: int) -> np.ndarray:
    """(..., NT, NS, 3) uint8 area-averaged by ``f`` along both st axes (rounded)."""
    if f == 1:
        return a
    nt, ns = (a.shape[-3] // f) * f, (a.shape[-2] // f) * f
    x = a[..., :nt, :ns, :].astype(np.float32)
    x = x.reshape(*a.shape[:-3], nt // f, f, ns // f, f, 3).mean(axis=(-4, -2))
    return np.round(x).astype(np.uint8)


class Lego:
    """Lego Knights' 17 x 17 views, cropped to any grid (the first rows and columns)."""

    def __init__(self, st_scale: int) -> None:
        from lightslab.lightfield.formats import read_stanford

        folder = datasets_dir() / "lego-knights-17x17"
        if not folder.is_dir():
            raise SystemExit(f"{folder}: Lego Knights missing (set LIGHTSLAB_DATA)")
        lf = read_stanford(folder, progress=False)
        self.a = np.ascontiguousarray(_area(np.asarray(lf.samples[0])[..., :3], st_scale))
        self.metadata = dict(lf.metadata)

    def crop(self, nv: int, nu: int) -> LightField:
        from lightslab.lightfield.formats import stanford_slab

        a = np.ascontiguousarray(self.a[:nv, :nu])
        nt, ns = a.shape[2:4]
        return LightField([stanford_slab(nu, nv, ns, nt, "lego")], [a], dict(self.metadata))


def dragon(n: int | None = None) -> LightField:
    """The lightpack dragon (4 slabs of 4 x 4 views), or its first ``n`` x ``n`` views."""
    from lightslab.lightfield import LightSlab
    from lightslab.lightfield.formats import read_lightpack

    lf = read_lightpack(datasets_dir() / "lightpack-dragon-4slab" / "unit4.lid", progress=False)
    slabs, samples = [], []
    for slab, s in zip(lf.slabs, lf.samples, strict=True):
        a = np.ascontiguousarray(np.asarray(s)[..., :3])
        if n is not None:
            a = np.ascontiguousarray(a[:n, :n])
            d = slab.to_dict()
            d["uv_samples"] = [n, n]
            slab = LightSlab.from_dict(d)
        slabs.append(slab)
        samples.append(a)
    return LightField(slabs, samples, dict(lf.metadata))


def analytic_4slab(uv_n: int, st_n: int) -> LightField:
    """The analytic textured scene (spheres and a plane) inside a 4-slab box, sampled
    exactly on ``uv_n`` x ``uv_n`` views of ``st_n`` x ``st_n`` pixels (the compression
    benchmark's ``sim`` set)."""
    return procedural_4slab(uv_n, st_n)


# -- settings --------------------------------------------------------------------------------
@dataclass(frozen=True)
class Family:
    """A setting and the curve measured around it on the reference grid."""

    name: str
    settings: CompressionSettings
    curve: tuple[CompressionSettings, ...]

    @property
    def multiple(self) -> int:
        s = self.settings
        m = math.lcm(s.tile[0], s.tile[1])
        return math.lcm(m, s.ref_spacing, s.pred_block_uv) if s.predicts else m


def _codebook_curve(s: CompressionSettings, quick: bool) -> tuple[CompressionSettings, ...]:
    def at(f: float) -> CompressionSettings:
        return s.with_(codebook=max(2, min(65536, round(s.codebook * f))),
                       codebook2=max(2, min(65536, round(s.codebook2 * f))))
    return (at(0.25), s) if quick else (at(0.25), s, at(4.0))


def families(quick: bool) -> list[Family]:
    base = CompressionSettings()
    pred = base.with_(mode="predictive", pred_block=4, pred_block_uv=4, entropy="ppmd")
    warp = pred.with_(mode="warp", codebook=1, ref_spacing=8, ref_quality=95)
    warp_q = (85, 95) if quick else (85, 95, 100)
    out = [
        Family("ordered 2x2x2x2 k1024", base.with_(mode="ordered", codebook=1024),
               ()),
        Family("pred refs/8 4x4x2x2 k256",
               pred.with_(tile=(4, 4, 2, 2), codebook=256, ref_spacing=8, ref_quality=95), ()),
        Family("pred refs/4 2x2x2x2 k256",
               pred.with_(tile=(2, 2, 2, 2), codebook=256, ref_spacing=4, ref_quality=90), ()),
        Family("warp refs/8", warp,
               tuple(warp.with_(ref_quality=q) for q in warp_q)),
    ]
    if not quick:
        out.insert(1, Family("ordered 2x2x2x2 k4096", base.with_(mode="ordered", codebook=4096),
                             ()))
        out.insert(2, Family("residual 2x2x2x2 k1024+64",
                             base.with_(mode="residual", codebook=1024, codebook2=64), ()))
    return [f if f.curve else Family(f.name, f.settings, _codebook_curve(f.settings, quick))
            for f in out]


def reference_axis(n: int, m: int) -> int:
    """The multiple of ``m`` nearest ``n`` (at least ``m``; ties round down). An axis of one
    view stays one view: the codec cuts its tile to the grid there and places one
    reference on it whatever the spacing, so one is the multiple there; a reference grid
    with more views along it would measure the redundancy between them, not what the grid's
    size costs."""
    return 1 if n == 1 else m * max(1, math.floor(n / m + 0.5 - 1e-9))


# -- measuring -------------------------------------------------------------------------------
def file_parts(path: Path) -> dict[str, int]:
    """Bytes per part of a ``.lfz`` file (:func:`read_lfz_sections`), and its reference
    views (the flat grey reference of each slab is not a view)."""
    _, header, sections = read_lfz_sections(path)
    pos = header_bytes(path)
    by_kind = {row["section"]: row for row in sections}

    def stored(kind: str) -> int:
        return int(by_kind[kind]["stored_bytes"]) if kind in by_kind else 0

    n_refs = int(by_kind["reference views"]["count"]) - len(header.slabs) if (
        "reference views" in by_kind) else 0
    return {"header": pos, "codebooks": stored("codebooks"), "indices": stored("indices"),
            "refs": stored("reference views"), "entries": stored("prediction entries"),
            "n_ref_views": n_refs, "rest": stored("depth")}


class Runner:
    """Compresses each (data, setting) once and remembers the figures."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.cache: dict[tuple[str, str], dict[str, Any]] = {}
        self.n = 0

    def run(self, key: str, lf: LightField, s: CompressionSettings) -> dict[str, Any]:
        ck = (key, json.dumps(s.to_dict(), sort_keys=True))
        if ck not in self.cache:
            path = self.folder / f"f{self.n}.lfz"
            self.n += 1
            t0 = time.perf_counter()
            res = compress_lightfield(lf, path, s)
            self.cache[ck] = {"ratio": res.ratio, "psnr_db": res.psnr_db,
                              "time_s": time.perf_counter() - t0, "bytes": res.file_bytes,
                              "parts": file_parts(path)}
            path.unlink()
        return self.cache[ck]


def psnr_on_curve(curve: list[tuple[float, float]], ratio: float) -> tuple[float, bool]:
    """PSNR at ``ratio`` on ``(ratio, psnr)`` points, linear in log ratio; True when
    extrapolated."""
    pts = sorted((math.log(r), p) for r, p in curve if r > 0 and math.isfinite(p))
    if len(pts) < 2:
        return (pts[0][1] if pts else math.nan), True
    x = math.log(ratio)
    xs = [p[0] for p in pts]
    j = int(np.clip(np.searchsorted(xs, x), 1, len(pts) - 1))
    (x0, y0), (x1, y1) = pts[j - 1], pts[j]
    y = y0 + (y1 - y0) * (x - x0) / (x1 - x0) if x1 > x0 else y0
    return float(y), not xs[0] <= x <= xs[-1]


@dataclass(frozen=True)
class Case:
    """A test grid: its name, data, and how to make its reference grid (None: no gap)."""

    name: str
    key: str
    lf: LightField
    reference: Any  # callable (m) -> (key, LightField) or None


def cases(quick: bool, st_scale: int) -> list[Case]:
    lego = Lego(st_scale)
    grids = [(17, 17), (16, 16), (13, 13), (9, 9), (17, 5), (1, 17), (11, 7)]
    out = []
    for nv, nu in grids:
        def ref(m: int, nv: int = nv, nu: int = nu) -> tuple[str, LightField]:
            rv, ru = min(16, reference_axis(nv, m)), min(16, reference_axis(nu, m))
            return f"lego{rv}x{ru}", lego.crop(rv, ru)
        out.append(Case(f"lego {nv}x{nu}", f"lego{nv}x{nu}", lego.crop(nv, nu), ref))
    # a single view: no grid to compare with (its file is mostly header and codebook)
    out.append(Case("lego 1x1", "lego1x1", lego.crop(1, 1), None))
    out.append(Case("dragon 4x(4x4)", "dragon", dragon(), None))
    def dragon_ref(m: int) -> tuple[str, LightField] | None:
        n = reference_axis(3, m)
        return None if n > 4 else (f"dragon{n}" if n < 4 else "dragon", dragon(n if n < 4 else None))
    out.append(Case("dragon 4x(3x3)", "dragon3", dragon(3), dragon_ref))
    st_n = 32 if quick else 64 * max(1, 2 // st_scale)
    out.append(Case(f"sim 4x(9x9) st{st_n}", "sim9", analytic_4slab(9, st_n),
                    lambda m: (f"sim{reference_axis(9, m)}",
                               analytic_4slab(reference_axis(9, m), st_n))))
    return out


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--quick", action="store_true",
                    help="four settings, Lego at st / 4 (about 3 minutes on 2 cores)")
    ap.add_argument("--st-scale", type=int, default=None,
                    help="area-average Lego's st images by this (default 2, --quick 4)")
    ap.add_argument("--json", type=Path, help="write the rows here")
    args = ap.parse_args(argv)
    st_scale = args.st_scale or (4 if args.quick else 2)
    t_start = time.perf_counter()
    rows: list[dict[str, Any]] = []
    fams = families(args.quick)
    with tempfile.TemporaryDirectory() as tmp:
        runner = Runner(Path(tmp))
        for case in cases(args.quick, st_scale):
            for fam in fams:
                r = runner.run(case.key, case.lf, fam.settings)
                row = {"grid": case.name, "setting": fam.name, **r,
                       "views": list(case.lf.slabs[0].shape[:2]),
                       "reference": None, "gap_db": None, "extrapolated": None}
                ref = case.reference(fam.multiple) if case.reference else None
                if ref is not None and ref[0] != case.key:
                    key, lf_ref = ref
                    curve = [runner.run(key, lf_ref, s) for s in fam.curve]
                    p_ref, ext = psnr_on_curve([(c["ratio"], c["psnr_db"]) for c in curve],
                                               r["ratio"])
                    row.update(reference=key, gap_db=p_ref - r["psnr_db"], extrapolated=ext,
                               reference_curve=[(c["ratio"], c["psnr_db"]) for c in curve])
                rows.append(row)
                g = "" if row["gap_db"] is None else f" gap {row['gap_db']:+.2f} dB vs {row['reference']}"
                print(f"  {case.name:18s} {fam.name:26s} {r['ratio']:7.1f}:1 "
                      f"{r['psnr_db']:6.2f} dB{g} ({r['time_s']:.1f} s)", file=sys.stderr,
                      flush=True)
    total_s = time.perf_counter() - t_start
    result = {"st_scale": st_scale, "quick": args.quick, "total_s": total_s, "rows": rows}
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(_finite(result), indent=1))
    print_table(rows, total_s, st_scale)
    return result


def _finite(x: Any) -> Any:
    """JSON-safe: a lossless file's infinite PSNR (and any NaN) written as null."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_finite(v) for v in x]
    return x


def print_table(rows: list[dict[str, Any]], total_s: float, st_scale: int) -> None:
    print(f"\nCompression on any uv grid (Lego st / {st_scale}); gap = PSNR of the reference "
          "grid's curve at this ratio - PSNR here (* extrapolated); ref views: reference "
          "views over all slabs")
    head = (f"{'grid':18s} {'setting':26s} {'ratio':>8s} {'PSNR dB':>8s} {'ref grid':>10s} "
            f"{'gap dB':>7s} {'ref views':>9s} {'indices kB':>10s} {'refs kB':>8s} "
            f"{'entries kB':>10s}")
    print(head)
    print("-" * len(head))
    for r in rows:
        gap = "" if r["gap_db"] is None else f"{r['gap_db']:+.2f}" + ("*" if r["extrapolated"] else "")
        p = r["parts"]
        print(f"{r['grid']:18s} {r['setting']:26s} {r['ratio']:7.1f}: {r['psnr_db']:8.2f} "
              f"{(r['reference'] or '-'):>10s} {gap:>7s} {p['n_ref_views']:9d} "
              f"{p['indices'] / 1e3:10.1f} {p['refs'] / 1e3:8.1f} {p['entries'] / 1e3:10.1f}")
    print(f"total {total_s:.0f} s")


if __name__ == "__main__":
    main()

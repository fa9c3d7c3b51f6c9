"""lightpack ``.lid`` light field descriptions (Stanford lightpack, LIF1.0) and their images.

File format
-----------
Line oriented; ``#`` starts a comment (to the end of the line); keywords are matched
without regard to case. Any number of slabs, each::

    SLAB        k basename          # k: a unique integer; images basename.U.V.ext
    SLAB_UV                         # then 4 corner lines: x y z w  a b
        x y z w  a b                #   (homogeneous corner, texture coordinates)
        ...
    SLAB_ST                         # 4 corner lines, as SLAB_UV
        ...
    SAMPLES_UV  NU NV               # uv grid (number of images along u, along v)
    SAMPLES_ST  NS NT               # st grid (image width, height in pixels)
    FORMAT      RGB                 # RGB, RGBA or LUM

``basename`` is relative to the ``.lid``'s folder. Images are ``basename.U.V.ext`` with
``ext`` one of ``tif``, ``tiff``, ``png``, ``rgb`` (SGI), ``rgba``, ``sgi``.

Sample conventions (read from lightpack's drawslab.perl, see the datasets README)
----------------------------------------------------------------------------------
* Image ``basename.U.V`` has its centre of projection at
  ``P0 + (P1 - P0) U / (NU - 1) + (P3 - P0) V / (NV - 1)``: the file's ``U`` is our ``iu``
  and ``V`` our ``iv``, with ``uv_centres="corner"`` (u = U / (NU - 1)).
* Each image's frame covers the st quadrilateral exactly; columns run from corner 0 towards
  corner 1 (``s = (col + 0.5) / NS``) and row 0 is the far side from corner 0 along
  corner 0 -> corner 3, so ``t = 1 - (row + 0.5) / NT``: ``st_centres="cell"``, t up the
  image, exactly our st convention.
* Hence ``samples[k][iv, iu] = image basename.iu.iv`` pixel for pixel; no flips.
* The images are RGBA with associated (premultiplied) alpha over a black background; the
  stored colour is kept as is and alpha is dropped (recorded in metadata).
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .._lightfield import LightField
from .._quad import GeometryError, Quad
from .._slab import LightSlab
from ._images import FormatError, ImageRef, ImportPlan, image_name_suffix, write_image_files

#: Image suffixes looked for, in this order, for ``basename.U.V``.
LIGHTPACK_IMAGE_SUFFIXES = (".tif", ".tiff", ".png", ".rgb", ".rgba", ".sgi")
LIGHTPACK_FORMATS = ("RGB", "RGBA", "LUM")
_KEYWORDS = ("SLAB", "SLAB_UV", "SLAB_ST", "SAMPLES_UV", "SAMPLES_ST", "FORMAT")
_NUMBER_RE = re.compile(r"^[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?$")


@dataclass
class LidSlab:
    """One ``SLAB`` block of a ``.lid`` file, with the line number of every keyword."""

    number: int
    basename: str
    line: int
    uv_rows: list[list[float]] = field(default_factory=list)
    st_rows: list[list[float]] = field(default_factory=list)
    samples_uv: tuple[int, int] | None = None
    samples_st: tuple[int, int] | None = None
    format: str | None = None
    lines: dict[str, int] = field(default_factory=dict)


def _read_lid_text(lid: Path) -> str:
    try:
        data = lid.read_bytes()
    except FileNotFoundError as exc:
        raise FormatError(f"{lid}: no such .lid file") from exc
    except IsADirectoryError as exc:
        raise FormatError(f"{lid}: is a directory, not a .lid file") from exc
    except OSError as exc:
        raise FormatError(f"{lid}: cannot read the .lid file ({exc.strerror or exc})") from exc
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise FormatError(
            f"{lid}:{line}: unreadable .lid file: not text (byte 0x{data[exc.start]:02x})"
        ) from exc


def _is_number(tok: str) -> bool:
    return bool(_NUMBER_RE.match(tok))


def parse_lid(path: str | Path) -> list[LidSlab]:
    """Parse a ``.lid`` file; raises :class:`FormatError` as ``"file:line: what"``."""
    lid = Path(path)
    text = _read_lid_text(lid)
    entries: list[tuple[int, list[str]]] = []
    for lineno, raw in enumerate(text.splitlines(), start=1):
        body = raw.split("#", 1)[0].strip()
        if body:
            entries.append((lineno, body.split()))
    slabs: list[LidSlab] = []
    cur: LidSlab | None = None
    pos = 0
    while pos < len(entries):
        ln, toks = entries[pos]
        pos += 1
        kw, args = toks[0].upper(), toks[1:]
        where = f"{lid}:{ln}"
        if kw not in _KEYWORDS:
            if _is_number(toks[0]):
                raise FormatError(
                    f"{where}: unexpected numbers; corner lines belong right after SLAB_UV "
                    "or SLAB_ST, 4 lines of 'x y z w a b' (a fifth corner line?)"
                )
            raise FormatError(
                f"{where}: unknown keyword {toks[0]!r} (expected one of {', '.join(_KEYWORDS)})"
            )
        if kw == "SLAB":
            if len(args) < 2:
                raise FormatError(
                    f"{where}: SLAB needs 2 values (number basename), got {len(args)}"
                )
            try:
                number = int(args[0])
            except ValueError:
                raise FormatError(f"{where}: SLAB number {args[0]!r} is not an integer") from None
            if any(s.number == number for s in slabs):
                raise FormatError(f"{where}: SLAB number {number} is used twice")
            if cur is not None:
                _check_complete(lid, cur)
            cur = LidSlab(number=number, basename=" ".join(args[1:]), line=ln)
            slabs.append(cur)
            continue
        if cur is None:
            raise FormatError(f"{where}: {kw} before any SLAB line")
        if kw in cur.lines:
            raise FormatError(
                f"{where}: {kw} given twice for slab {cur.number} (first at line {cur.lines[kw]})"
            )
        cur.lines[kw] = ln
        if kw in ("SLAB_UV", "SLAB_ST"):
            corner_lines: list[tuple[int, list[str]]] = [(ln, args)] if args else []
            while len(corner_lines) < 4:
                if pos >= len(entries) or not _is_number(entries[pos][1][0]):
                    found = f"line {entries[pos][0]}" if pos < len(entries) else "the end of file"
                    raise FormatError(
                        f"{where}: {kw} needs 4 corner lines of 'x y z w a b', got "
                        f"{len(corner_lines)} before {found}"
                    )
                corner_lines.append(entries[pos])
                pos += 1
            rows = []
            for i, (cl, ctoks) in enumerate(corner_lines):
                if len(ctoks) != 6:
                    raise FormatError(
                        f"{lid}:{cl}: {kw} corner {i}: wrong number of values: expected 6 "
                        f"(x y z w a b), got {len(ctoks)}"
                    )
                bad = [t for t in ctoks if not _is_number(t)]
                if bad:
                    raise FormatError(f"{lid}:{cl}: {kw} corner {i}: non-numeric value {bad[0]!r}")
                rows.append([float(t) for t in ctoks])
            if kw == "SLAB_UV":
                cur.uv_rows = rows
            else:
                cur.st_rows = rows
        elif kw in ("SAMPLES_UV", "SAMPLES_ST"):
            if len(args) != 2:
                raise FormatError(
                    f"{where}: {kw} needs 2 values, got {len(args)} ({' '.join(args)!r})"
                )
            try:
                n = (int(args[0]), int(args[1]))
            except ValueError:
                raise FormatError(
                    f"{where}: {kw} values must be positive integers, got {' '.join(args)!r}"
                ) from None
            if min(n) < 1:
                raise FormatError(f"{where}: {kw} values must be positive, got {n[0]} {n[1]}")
            if kw == "SAMPLES_UV":
                cur.samples_uv = n
            else:
                cur.samples_st = n
        else:  # FORMAT
            if len(args) != 1:
                raise FormatError(f"{where}: FORMAT needs 1 value, got {len(args)}")
            if args[0].upper() not in LIGHTPACK_FORMATS:
                choices = ", ".join(LIGHTPACK_FORMATS)
                raise FormatError(f"{where}: unsupported FORMAT {args[0]!r} (one of {choices})")
            cur.format = args[0].upper()
    if not slabs:
        raise FormatError(f"{lid}: no SLAB in this .lid file")
    _check_complete(lid, slabs[-1])
    return slabs


def _check_complete(lid: Path, s: LidSlab) -> None:
    missing = [kw for kw in ("SLAB_UV", "SLAB_ST", "SAMPLES_UV", "SAMPLES_ST") if kw not in s.lines]
    if missing:
        raise FormatError(f"{lid}:{s.line}: slab {s.number} lacks {', '.join(missing)}")


def lid_slab_geometry(lid: Path, s: LidSlab) -> LightSlab:
    """The :class:`LightSlab` of a parsed block; geometry errors name the file and line."""
    assert s.samples_uv is not None and s.samples_st is not None
    quads = []
    for kw, rows in (("SLAB_UV", s.uv_rows), ("SLAB_ST", s.st_rows)):
        a = np.asarray(rows, dtype=np.float64)
        try:
            quads.append(Quad(a[:, :4], a[:, 4:], name=f"slab {s.number} {kw}"))
        except GeometryError as exc:
            raise FormatError(f"{lid}:{s.lines[kw]}: {exc}") from exc
    try:
        return LightSlab(
            quads[0], quads[1], s.samples_uv, s.samples_st, "corner", "cell", name=s.basename
        )
    except GeometryError as exc:
        raise FormatError(f"{lid}:{s.line}: slab {s.number}: {exc}") from exc


def plan_lightpack(path: str | Path) -> ImportPlan:
    """Parse a ``.lid`` and find every image (none is decoded yet)."""
    lid = Path(path)
    parsed = parse_lid(lid)
    base_dir = lid.parent
    slabs: list[LightSlab] = []
    images: list[ImageRef] = []
    slab_meta: list[dict[str, Any]] = []
    listings: dict[Path, set[str]] = {}
    for k, s in enumerate(parsed):
        slab = lid_slab_geometry(lid, s)
        slabs.append(slab)
        stem = base_dir / s.basename
        folder = stem.parent
        if folder not in listings:
            listings[folder] = set(os.listdir(folder)) if folder.is_dir() else set()
        names = listings[folder]
        nu, nv = slab.uv_samples
        suffixes: set[str] = set()
        for iv in range(nv):
            for iu in range(nu):
                base = f"{stem.name}.{iu}.{iv}"
                hit = next((x for x in LIGHTPACK_IMAGE_SUFFIXES if base + x in names), None)
                if hit is None:
                    raise FormatError(
                        f"{lid}:{s.line}: missing image {folder / base}"
                        f"{{{','.join(LIGHTPACK_IMAGE_SUFFIXES)}}} of slab {s.number} "
                        f"(SAMPLES_UV {nu} {nv}, line {s.lines['SAMPLES_UV']})"
                    )
                suffixes.add(hit)
                images.append(
                    ImageRef(
                        k,
                        iv,
                        iu,
                        folder / (base + hit),
                        origin=f"{lid}:{s.line}",
                        size_origin=f"{lid}:{s.lines['SAMPLES_ST']}",
                    )
                )
        for extra in (f"{stem.name}.{nu}.0", f"{stem.name}.0.{nv}"):
            if any(extra + x in names for x in LIGHTPACK_IMAGE_SUFFIXES):
                raise FormatError(
                    f"{lid}:{s.lines['SAMPLES_UV']}: inconsistent sample counts: SAMPLES_UV "
                    f"says {nu} x {nv} images but {folder / extra}.* exists"
                )
        slab_meta.append(
            {
                "number": s.number,
                "basename": s.basename,
                "format": s.format or "RGB",
                "image_suffixes": sorted(suffixes),
                "line": s.line,
            }
        )
    metadata: dict[str, Any] = {
        "source": {"format": "lightpack", "path": str(lid.resolve()), "n_images": len(images)},
        "lightpack": {"lid": lid.name, "slabs": slab_meta},
    }
    return ImportPlan(slabs=slabs, metadata=metadata, images=images)


def read_lightpack(path: str | Path, progress: bool = True) -> LightField:
    """Import a ``.lid`` and its images into memory. ``metadata["source"]
    ["alpha_dropped_slabs"]`` lists the slabs whose images had alpha."""
    return plan_lightpack(path).to_lightfield(progress=progress)


def _fmt(x: float) -> str:
    """Shortest text that reads back as exactly the same float."""
    r = repr(float(x))
    return r[:-2] if r.endswith(".0") else r


def _lightpack_quads(slab: LightSlab) -> tuple[Quad, Quad]:
    """uv and st quads re-cut so that the slab's samples sit where lightpack puts them
    (uv "corner", st "cell"); the same quads when they already do."""
    out = []
    for quad, n, centres, want in (
        (slab.uv, slab.uv_samples, slab.uv_centres, "corner"),
        (slab.st, slab.st_samples, slab.st_centres, "cell"),
    ):
        if centres == want:
            out.append(quad)
            continue
        # Texture range covered by the first..last sample centres ("cell" -> "corner") or
        # by the cells around corner-placed samples ("corner" -> "cell").
        lo, hi = [], []
        for nk in n:
            if want == "corner":
                if nk < 2:
                    raise FormatError(
                        f"{slab.name}: cannot express cell-centred uv samples with a single "
                        "sample along an axis in a .lid"
                    )
                lo.append(0.5 / nk)
                hi.append(1 - 0.5 / nk)
            else:
                if nk < 2:
                    raise FormatError(f"{slab.name}: cannot re-cut a 1-sample corner st axis")
                lo.append(-0.5 / (nk - 1))
                hi.append(1 + 0.5 / (nk - 1))
        # Sample positions are absolute texture coordinates, so the new corners are the old
        # map at the new range; with unit-square texture the map is the same projectivity.
        new_tex = [[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]]
        corners = quad.tex_to_xyzw(np.asarray(new_tex))
        out.append(Quad(corners, [[0, 0], [1, 0], [1, 1], [0, 1]], name=quad.name))
    return out[0], out[1]


def write_lightpack(
    lf: LightField,
    out_dir: str | Path,
    image_format: str = "tif",
    lid_name: str | None = None,
    overwrite: bool = False,
    progress: bool = True,
) -> Path:
    """Export as a ``.lid`` plus images ``basename.U.V.tif|png``; returns the ``.lid`` path.

    Basenames, slab numbers and the ``.lid`` name come from lightpack metadata when the
    light field was imported from one, else ``slabK/image`` and ``lightfield.lid``. Floats
    are written in shortest round-trip form, so re-importing gives the same geometry.
    TIFF (LZW) and PNG are lossless. Existing files are replaced only with ``overwrite``.
    """
    out = Path(out_dir)
    suffix = image_name_suffix(image_format)
    if suffix in (".jpg", ".jpeg"):
        raise FormatError("lightpack images are tif or png (lossless), not jpg")
    info = lf.metadata.get("lightpack")
    meta_slabs = info.get("slabs") if isinstance(info, dict) else None
    if not (isinstance(meta_slabs, list) and len(meta_slabs) == len(lf.slabs)):
        meta_slabs = None
    lid_name = lid_name or (
        str(info["lid"]) if meta_slabs and isinstance(info, dict) else "lightfield.lid"
    )
    if Path(lid_name).name != lid_name:
        raise FormatError(f"{lid_name!r}: the .lid name must be a plain file name")
    plan: list[tuple[int, str]] = []
    for k in range(len(lf.slabs)):
        number, basename = k, f"slab{k}/image"
        if meta_slabs is not None:
            m = meta_slabs[k]
            cand = str(m.get("basename", ""))
            # Never write outside out_dir.
            if cand and not Path(cand).is_absolute() and ".." not in Path(cand).parts:
                number, basename = int(m.get("number", k)), cand
        plan.append((number, basename))
    if len({b for _, b in plan}) != len(plan) or len({n for n, _ in plan}) != len(plan):
        plan = [(k, f"slab{k}/image") for k in range(len(lf.slabs))]
    lid = out / lid_name
    targets = [lid] + [
        out / f"{basename}.{iu}.{iv}{suffix}"
        for (_, basename), slab in zip(plan, lf.slabs, strict=True)
        for iv in range(slab.shape[0])
        for iu in range(slab.shape[1])
    ]
    clash = next((p for p in targets if p.exists()), None)
    if clash is not None and not overwrite:
        raise FormatError(f"{clash}: exists; use overwrite / --overwrite")
    out.mkdir(parents=True, exist_ok=True)
    lines = [
        "# LIF1.0",
        "# Written by lightslab. Samples: image basename.U.V has its centre of projection at",
        "# uv texture (U/(NU-1), V/(NV-1)); pixel (col, row) centre at st texture",
        "# ((col+0.5)/NS, 1-(row+0.5)/NT).",
        "",
    ]
    for (number, basename), slab in zip(plan, lf.slabs, strict=True):
        uv, st = _lightpack_quads(slab)
        lines.append(f"SLAB\t\t{number} {basename}")
        for kw, quad in (("SLAB_UV", uv), ("SLAB_ST", st)):
            lines.append(kw)
            for X, T in zip(quad.corners_xyzw, quad.tex, strict=True):
                lines.append(
                    "\t\t" + " ".join(_fmt(v) for v in X) + " \t" + " ".join(_fmt(v) for v in T)
                )
        lines.append(f"SAMPLES_UV\t{slab.uv_samples[0]} {slab.uv_samples[1]}")
        lines.append(f"SAMPLES_ST\t{slab.st_samples[0]} {slab.st_samples[1]}")
        lines.append("FORMAT\t\tRGB")
        lines.append("")
    items = (
        (
            out / f"{basename}.{iu}.{iv}{suffix}",
            np.ascontiguousarray(np.asarray(lf.samples[k][iv, iu])[:, :, :3], np.uint8),
        )
        for k, ((_, basename), slab) in enumerate(zip(plan, lf.slabs, strict=True))
        for iv in range(slab.shape[0])
        for iu in range(slab.shape[1])
    )
    write_image_files(items, len(targets) - 1, f"writing {out.name}", progress=progress)
    tmp_lid = lid.with_name(f".{lid.name}.partial")
    tmp_lid.write_text("\n".join(lines))
    os.replace(tmp_lid, lid)
    return lid

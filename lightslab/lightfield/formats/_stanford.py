"""Stanford (New) Light Field Archive folders: ``out_RR_CC_Y_X.png|jpg``.

Files
-----
``out_RR_CC_Y_X.ext``: ``RR`` is the camera row (our ``iv``), ``CC`` the camera column
(``iu``), ``Y`` and ``X`` the archive's camera parallax (kept in metadata, unused for
geometry: they relate to the centre of projection only by an unknown scale and
translation). ``_Y_X`` may be absent (``out_RR_CC.png``). Rows and columns may start at any
number; they must form a complete grid. Other files in the folder are ignored.
``samples[0][iv, iu] = image out_RR_CC`` with ``iv = RR - RR_min``, ``iu = CC - CC_min``.

Geometry (invented: the archive does not give one; version ``"stanford-grid-v1"``)
------------------------------------------------------------------------------------
The images are rectified onto a common plane, so the set is one two-plane slab. World frame:
x right, y down, z forward (OpenCV's camera frame for the central camera); units are
*grid steps* (one camera spacing).

* uv plane ``z = 0``: uv sample ``(iu, iv)`` lies at ``x = iu - (NU - 1) / 2``,
  ``y = iv - (NV - 1) / 2`` (``uv_centres="corner"``: u = 0 at column 0, v = 0 at row 0; a
  single row or column gets a quad one step wide). uv corners in texture order
  (0,0) (1,0) (1,1) (0,1) are top-left, top-right, bottom-right, bottom-left.
* st plane ``z = D`` with ``D = 2 (N - 1)`` grid steps, ``N = max(NU, NV)`` (at least 2).
  The st quad is the image frame of a centred camera with focal length
  ``f = 1.25 max(NS, NT)`` pixels (about 44 degrees across the longer side) and square
  pixels: ``NS D / f`` wide, ``NT D / f`` high, centred on the z axis. Image columns run
  along +x (``s``), rows along +y (down); ``t`` runs up the image (``st_centres="cell"``:
  column c at ``s = (c + 0.5) / NS``, row r at ``t = 1 - (r + 0.5) / NT``), so st corners
  (0,0) (1,0) (1,1) (0,1) are bottom-left, bottom-right, top-right, top-left.

Zero disparity (the stored st plane) is the archive's rectification plane.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np

from .._lightfield import LightField
from .._quad import Quad
from .._slab import LightSlab
from ._images import (
    FormatError,
    ImageRef,
    ImportPlan,
    image_name_suffix,
    read_image,
    write_image_files,
)

STANFORD_GEOMETRY = "stanford-grid-v1"
#: Focal length of the invented st frame, in st pixels per longer image side.
STANFORD_FOCAL_PER_SIDE = 1.25

_NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_NAME_RE = re.compile(rf"^out_(\d+)_(\d+)(?:_({_NUM})_({_NUM}))?\.(png|jpe?g)$", re.IGNORECASE)


def stanford_slab(nu: int, nv: int, ns: int, nt: int, name: str = "stanford") -> LightSlab:
    """The documented invented geometry (see the module docstring) for a grid and image size."""
    hu = max((nu - 1) / 2.0, 0.5)
    hv = max((nv - 1) / 2.0, 0.5)
    unit = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]
    uv = Quad(
        [[-hu, -hv, 0.0, 1.0], [hu, -hv, 0.0, 1.0], [hu, hv, 0.0, 1.0], [-hu, hv, 0.0, 1.0]],
        unit,
        name=f"{name} uv",
    )
    dist = float(max(2 * (max(nu, nv) - 1), 2))
    focal_px = STANFORD_FOCAL_PER_SIDE * max(ns, nt)
    hw = 0.5 * ns * dist / focal_px
    hh = 0.5 * nt * dist / focal_px
    st = Quad(
        [
            [-hw, hh, dist, 1.0],
            [hw, hh, dist, 1.0],
            [hw, -hh, dist, 1.0],
            [-hw, -hh, dist, 1.0],
        ],
        unit,
        name=f"{name} st",
    )
    return LightSlab(uv, st, (nu, nv), (ns, nt), "corner", "cell", name)


def plan_stanford(folder: str | Path) -> ImportPlan:
    """Scan a Stanford archive folder (reads only the first image, for its size)."""
    d = Path(folder)
    if not d.is_dir():
        raise FormatError(f"{d}: not a folder (a Stanford archive set is a folder of images)")
    found: dict[tuple[int, int], tuple[Path, tuple[float, float] | None]] = {}
    for p in sorted(d.iterdir()):
        m = _NAME_RE.match(p.name)
        if m is None or not p.is_file():
            continue
        rc = (int(m.group(1)), int(m.group(2)))
        if rc in found:
            raise FormatError(
                f"{d}: two images for row {rc[0]}, column {rc[1]}: {found[rc][0].name} and {p.name}"
            )
        yx = (float(m.group(3)), float(m.group(4))) if m.group(3) is not None else None
        found[rc] = (p, yx)
    if not found:
        raise FormatError(f"{d}: no images named out_RR_CC_Y_X.png|jpg in this folder")
    rows = sorted({r for r, _ in found})
    cols = sorted({c for _, c in found})
    row0, col0 = rows[0], cols[0]
    nv, nu = rows[-1] - row0 + 1, cols[-1] - col0 + 1
    missing = [
        (r, c)
        for r in range(row0, row0 + nv)
        for c in range(col0, col0 + nu)
        if (r, c) not in found
    ]
    if missing:
        shown = ", ".join(f"out_{r:02d}_{c:02d}" for r, c in missing[:5])
        raise FormatError(
            f"{d}: missing image(s) in the {nv} x {nu} grid: {shown}"
            + (f" and {len(missing) - 5} more" if len(missing) > 5 else "")
        )
    first = found[(row0, col0)][0]
    img0, _ = read_image(first)
    nt, ns = img0.shape[:2]
    slab = stanford_slab(nu, nv, ns, nt)
    have_yx = all(v[1] is not None for v in found.values())
    parallax = (
        [
            [list(found[(row0 + iv, col0 + iu)][1] or (0.0, 0.0)) for iu in range(nu)]
            for iv in range(nv)
        ]
        if have_yx
        else None
    )
    images = [
        ImageRef(0, iv, iu, found[(row0 + iv, col0 + iu)][0], size_origin=f"{d}")
        for iv in range(nv)
        for iu in range(nu)
    ]
    suffixes = sorted({p.suffix.lower() for p, _ in found.values()})
    metadata: dict[str, Any] = {
        "source": {
            "format": "stanford",
            "path": str(d.resolve()),
            "image_suffixes": suffixes,
            "n_images": len(found),
        },
        "stanford": {
            "geometry": STANFORD_GEOMETRY,
            "units": "grid steps",
            "first_row": row0,
            "first_col": col0,
            # parallax_yx[iv][iu] = [Y, X] from the file names (null when absent).
            "parallax_yx": parallax,
        },
    }
    return ImportPlan(slabs=[slab], metadata=metadata, images=images)


def read_stanford(folder: str | Path, progress: bool = True) -> LightField:
    """Import a Stanford archive folder into memory (one slab)."""
    return plan_stanford(folder).to_lightfield(progress=progress)


def stanford_file_names(lf: LightField, slab: int, suffix: str) -> list[list[str]]:
    """``names[iv][iu]``: archive file names for slab ``slab``, keeping the original row and
    column numbering and Y_X parallax numbers when the metadata has them (else 0.000000)."""
    nv, nu = lf.slabs[slab].shape[:2]
    info = lf.metadata.get("stanford") if len(lf.slabs) == 1 else None
    info = info if isinstance(info, dict) else {}
    row0 = int(info.get("first_row", 0))
    col0 = int(info.get("first_col", 0))
    yx = info.get("parallax_yx")
    if not (
        isinstance(yx, list)
        and len(yx) == nv
        and all(isinstance(r, list) and len(r) == nu for r in yx)
    ):
        yx = None
    width = max(2, len(str(row0 + nv - 1)), len(str(col0 + nu - 1)))
    names = []
    for iv in range(nv):
        row = []
        for iu in range(nu):
            y, x = (float(yx[iv][iu][0]), float(yx[iv][iu][1])) if yx else (0.0, 0.0)
            row.append(f"out_{row0 + iv:0{width}d}_{col0 + iu:0{width}d}_{y:.6f}_{x:.6f}{suffix}")
        names.append(row)
    return names


def write_stanford(
    lf: LightField,
    out_dir: str | Path,
    image_format: str = "png",
    slab: int | None = None,
    overwrite: bool = False,
    jpeg_quality: int = 95,
    progress: bool = True,
) -> list[Path]:
    """Export one slab as a Stanford archive folder; returns the files written.

    ``image_format`` is ``"png"`` (lossless: re-importing gives the same pixels) or
    ``"jpg"`` (lossy, ``jpeg_quality``). The archive holds one slab: a light field with
    several needs ``slab``. Existing archive images in ``out_dir`` are replaced only with
    ``overwrite``. Geometry is not written (the importer re-invents it from the grid).
    """
    out = Path(out_dir)
    suffix = image_name_suffix(image_format)
    if suffix in (".tif", ".tiff"):
        raise FormatError("Stanford archive images are png or jpg, not tif")
    if slab is None:
        if len(lf.slabs) != 1:
            raise FormatError(
                f"a Stanford archive holds one slab; this light field has {len(lf.slabs)}: "
                "choose one (slab=K, --slab K)"
            )
        slab = 0
    if not 0 <= slab < len(lf.slabs):
        raise FormatError(f"no slab {slab} (the light field has {len(lf.slabs)})")
    if out.exists() and not out.is_dir():
        raise FormatError(f"{out}: exists and is not a folder")
    existing = [p for p in out.iterdir() if _NAME_RE.match(p.name)] if out.is_dir() else []
    if existing and not overwrite:
        raise FormatError(
            f"{out}: already holds Stanford archive images ({existing[0].name}, ...); "
            "use overwrite / --overwrite"
        )
    for p in existing:
        p.unlink()
    out.mkdir(parents=True, exist_ok=True)
    names = stanford_file_names(lf, slab, suffix)
    arr = lf.samples[slab]
    nv, nu = lf.slabs[slab].shape[:2]
    items = (
        (out / names[iv][iu], np.ascontiguousarray(np.asarray(arr[iv, iu])[:, :, :3], np.uint8))
        for iv in range(nv)
        for iu in range(nu)
    )
    return write_image_files(items, nv * nu, f"writing {out.name}", jpeg_quality, progress)

"""The compression benchmark's test sets: Lego Knights as shipped and cropped to other uv
grids, the lightpack dragon, and a simulated (analytic) 4-slab field.

Each set has a name for ``--sets``; crops of Lego Knights keep the middle views (rows
``(17 - NV) // 2`` on, columns ``(17 - NU) // 2`` on), so the 16 x 16 crop is the first 16
rows and columns, as the compression benchmark used before. Grid sizes are written
``NU x NV`` (uv columns x rows), as the issue lists them.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import numpy as np

from lightslab.lightfield import LightField

REPO = Path(__file__).resolve().parents[1]


def datasets_dir() -> Path:
    """``LIGHTSLAB_DATA``, else ``../shared/datasets`` beside the checkout."""
    env = os.environ.get("LIGHTSLAB_DATA")
    return Path(env) if env else REPO.parent / "shared" / "datasets"


@cache
def _lego_as_shipped() -> np.ndarray:
    """(17, 17, 256, 256, 3) uint8, read once per run (every crop slices it)."""
    from lightslab.lightfield.formats import read_stanford

    path = datasets_dir() / "lego-knights-17x17"
    if not path.is_dir():
        raise FileNotFoundError(f"{path}: Lego Knights not found (set LIGHTSLAB_DATA to the "
                                "folder holding lego-knights-17x17)")
    lf = read_stanford(path, progress=False)
    return np.asarray(lf.samples[0])[..., :3]


def lego_knights(nu: int = 16, nv: int | None = None) -> LightField:
    """Lego Knights cropped to ``nu`` uv columns x ``nv`` rows (default square) of its
    17 x 17 views, the middle ones; 256 x 256 st samples each."""
    from lightslab.lightfield.formats import stanford_slab

    nv = nu if nv is None else nv
    full = _lego_as_shipped()
    NV, NU = full.shape[:2]
    if not (1 <= nu <= NU and 1 <= nv <= NV):
        raise ValueError(f"Lego Knights has {NU} x {NV} views; cannot crop {nu} x {nv}")
    v0, u0 = (NV - nv) // 2, (NU - nu) // 2
    a = np.ascontiguousarray(full[v0:v0 + nv, u0:u0 + nu])
    nt, ns = a.shape[2:4]
    return LightField([stanford_slab(nu, nv, ns, nt, "lego")], [a],
                      {"source": "Lego Knights", "uv_crop": [u0, v0, nu, nv]})


def dragon() -> LightField:
    """The lightpack dragon: 4 slabs of 4 x 4 views of 128 x 128, RGB (alpha dropped)."""
    from lightslab.lightfield.formats import read_lightpack

    path = datasets_dir() / "lightpack-dragon-4slab" / "unit4.lid"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: the lightpack dragon not found (set LIGHTSLAB_DATA)")
    lf = read_lightpack(path, progress=False)
    return LightField(list(lf.slabs), [np.ascontiguousarray(np.asarray(s)[..., :3])
                                       for s in lf.samples], dict(lf.metadata))


def procedural_4slab(uv_n: int = 8, st_n: int = 128) -> LightField:
    """A simulated 4-slab field: analytic textured spheres and a checkered plane, sampled
    exactly (stands in for a simulated scan); ``uv_n`` x ``uv_n`` views of ``st_n``^2."""
    from lightslab.lightfield import AnalyticScene, four_slab_box

    scene = AnalyticScene(background_rgb=(0.0, 0.0, 0.0))
    scene.add_sphere([0.0, 0.0, 0.0], 0.6, freq=3.0, seed=1)
    scene.add_sphere([0.45, 0.35, 0.3], 0.3, freq=6.0, seed=2)
    scene.add_plane([0.0, -0.7, 0.0], [1, 0, 0], [0, 0, 1], (0.9, 0.9), freq=2.0, seed=3,
                    checker=0.25)
    slabs = four_slab_box(uv_n=uv_n, st_n=st_n)
    return LightField(slabs, [scene.sample_slab(s) for s in slabs], {"source": "analytic"})


@dataclass(frozen=True)
class TestSet:
    """One test set: ``kind`` picks the mode list (``lego``: one dense slab; ``multi``:
    several small slabs)."""

    name: str
    description: str
    kind: str
    load: Callable[[], LightField]


SETS: dict[str, TestSet] = {s.name: s for s in (
    TestSet("lego17", "Lego Knights as shipped, 17 x 17 views of 256 x 256", "lego",
            lambda: lego_knights(17)),
    TestSet("lego16", "Lego Knights, middle 16 x 16 views", "lego", lambda: lego_knights(16)),
    TestSet("lego13", "Lego Knights, middle 13 x 13 views", "lego", lambda: lego_knights(13)),
    TestSet("lego9", "Lego Knights, middle 9 x 9 views", "lego", lambda: lego_knights(9)),
    TestSet("lego17x5", "Lego Knights, 17 columns x the middle 5 rows of views", "lego",
            lambda: lego_knights(17, 5)),
    TestSet("dragon", "lightpack dragon, 4 slabs of 4 x 4 views of 128 x 128", "multi",
            dragon),
    TestSet("sim", "simulated: analytic scene, 4 slabs of 8 x 8 views of 128 x 128", "multi",
            procedural_4slab),
    # --quick's smaller stand-ins
    TestSet("lego5", "Lego Knights, middle 5 x 5 views (quick)", "lego",
            lambda: lego_knights(5)),
    TestSet("sim-small", "simulated: 4 slabs of 4 x 4 views of 128 x 128 (quick)", "multi",
            lambda: procedural_4slab(4, 128)),
)}

# as shipped first (the quality lines), then the cheaper sets, the two big crops last
FULL_SETS = ("lego17", "lego9", "lego17x5", "dragon", "sim", "lego13", "lego16")
QUICK_SETS = ("lego5", "dragon", "sim-small")


def parse_sets(text: str | None, quick: bool) -> list[TestSet]:
    """``--sets a,b`` (names of :data:`SETS`), or the run's default list."""
    if not text:
        return [SETS[n] for n in (QUICK_SETS if quick else FULL_SETS)]
    names = [n.strip() for n in text.split(",") if n.strip()]
    unknown = [n for n in names if n not in SETS]
    if unknown:
        raise SystemExit(f"--sets: unknown {', '.join(unknown)}; choose from {', '.join(SETS)}")
    return [SETS[n] for n in names]

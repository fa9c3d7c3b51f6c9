"""Procedural textures for the built-in scenes, as RGB uint8 images (rows top-first).

The patterns are chosen to expose the light field's failure modes: fine checkers and
stripes alias when the st sampling is too coarse, multi-octave noise gives every surface
texture for parallax to act on.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from lightslab.lightfield import U8

from ._config import ConfigError, TextureConfig


def _mix(mask: NDArray[np.float64], rgb1: tuple[float, float, float],
         rgb2: tuple[float, float, float]) -> U8:
    c1 = np.asarray(rgb1, dtype=np.float64)
    c2 = np.asarray(rgb2, dtype=np.float64)
    img = mask[..., None] * c1 + (1.0 - mask[..., None]) * c2
    return np.clip(np.rint(img * 255.0), 0, 255).astype(np.uint8)


def _value_noise(n: int, seed: int) -> NDArray[np.float64]:
    """Sum of bilinearly upsampled random grids, octaves 4..n/2 cells, 1/f weighted."""
    rng = np.random.default_rng(seed)
    out = np.zeros((n, n), dtype=np.float64)
    total = 0.0
    cells = 4
    while cells <= n // 2:
        grid = rng.random((cells + 1, cells + 1)).astype(np.float32)
        up = cv2.resize(grid, (n, n), interpolation=cv2.INTER_CUBIC).astype(np.float64)
        weight = 1.0 / np.sqrt(cells)
        out += weight * up
        total += weight
        cells *= 2
    out /= total
    lo, hi = np.percentile(out, [1, 99])
    return np.clip((out - lo) / max(hi - lo, 1e-9), 0.0, 1.0)


def make_texture(cfg: TextureConfig) -> U8:
    """The (size_px, size_px, 3) texture image, or the file for ``kind: image``."""
    n = cfg.size_px
    if cfg.kind == "image":
        if not cfg.path:
            raise ConfigError("texture kind 'image' needs a path")
        img = cv2.imread(str(cfg.path), cv2.IMREAD_COLOR)
        if img is None:
            raise ConfigError(f"{cfg.path}: cannot read texture image")
        return np.ascontiguousarray(img[..., ::-1], dtype=np.uint8)
    yy, xx = (np.mgrid[0:n, 0:n].astype(np.float64) + 0.5) / n
    if cfg.kind in ("checker", "chessboard"):
        mask = ((np.floor(xx * cfg.cells) + np.floor(yy * cfg.cells)) % 2 == 0).astype(float)
    elif cfg.kind == "stripes":
        mask = (np.floor(xx * cfg.cells * 2) % 2 == 0).astype(float)
    elif cfg.kind == "rings":
        r = np.hypot(xx - 0.5, yy - 0.5)
        mask = 0.5 + 0.5 * np.cos(2 * np.pi * cfg.cells * r * r * 4)
    elif cfg.kind == "grid":
        f = (xx * cfg.cells) % 1.0
        g = (yy * cfg.cells) % 1.0
        mask = ((f < 0.08) | (g < 0.08)).astype(float)
        mask = np.maximum(mask, 0.35 * _value_noise(n, cfg.seed))
    elif cfg.kind == "noise":
        mask = _value_noise(n, cfg.seed)
    else:  # pragma: no cover - pydantic restricts the literal
        raise ConfigError(f"unknown texture kind {cfg.kind!r}")
    return _mix(mask, cfg.rgb1, cfg.rgb2)


def png_bytes(img: U8) -> bytes:
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(img[..., ::-1]))
    if not ok:  # pragma: no cover
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def mesh_bytes(path: str) -> bytes:
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{p}: mesh file not found")
    if p.suffix.lower() not in (".obj", ".stl", ".ply"):
        raise ConfigError(f"{p}: mesh must be OBJ, STL or PLY")
    return p.read_bytes()

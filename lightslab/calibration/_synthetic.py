"""An exact synthetic camera for calibration tests: a board seen through a known lens.

Inverse mapping: each output pixel is split into ``supersample x supersample`` sub-pixels
(at ``x + (k + 0.5) / s - 0.5``, pixel-centre convention), each sub-pixel is unprojected
through the lens, its ray meets the board plane z = 0 (board frame of :mod:`._board`), and
the board PNG is sampled there from a mip pyramid (trilinear, level from the local
footprint), so the image integrates the board over each pixel's area. Known truth for
every corner: ``lens.project(T_cam_board @ corner)``.
"""

from __future__ import annotations

from functools import lru_cache

import cv2
import numba
import numpy as np
from numpy.typing import NDArray

from lightslab.lightfield import F64

from ._board import BoardSpec
from ._lens import LensModel


@lru_cache(maxsize=4)
def _pyramid(spec: BoardSpec, levels: int = 6) -> tuple[NDArray[np.float32], ...]:
    tex = spec.render_png(with_text=False).astype(np.float32)
    k = 2**levels
    h, w = tex.shape
    tex = cv2.copyMakeBorder(tex, 0, (-h) % k, 0, (-w) % k, cv2.BORDER_CONSTANT, value=255.0)
    out = [tex]
    for _ in range(levels):
        t = out[-1]
        out.append(cv2.resize(t, (t.shape[1] // 2, t.shape[0] // 2), interpolation=cv2.INTER_AREA))
    return tuple(np.asarray(t, dtype=np.float32) for t in out)


_RAY_CACHE: dict[tuple[str, bytes, tuple[int, int], int], F64] = {}


def _subpixel_rays(lens: LensModel, supersample: int) -> F64:
    key = (lens.lensmodel, lens.intrinsics.tobytes(), lens.imagersize, supersample)
    if key not in _RAY_CACHE:
        w, h = lens.imagersize
        s = supersample
        off = (np.arange(s) + 0.5) / s - 0.5
        xs = (np.arange(w)[:, None] + off[None, :]).ravel()
        ys = (np.arange(h)[:, None] + off[None, :]).ravel()
        q = np.stack(np.meshgrid(xs, ys), axis=-1)
        if len(_RAY_CACHE) > 6:
            _RAY_CACHE.clear()
        _RAY_CACHE[key] = lens.unproject_dense(q)
    return _RAY_CACHE[key]


@numba.njit(cache=True)
def _board_hits(
    v: np.ndarray,
    R: np.ndarray,
    t: np.ndarray,
    ox: float,
    oy: float,
    ppm: float,
    s: int,
    max_level: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per sub-pixel: board PNG position (level-0 px, float32), hit mask, and mip level
    log2(footprint) from the larger of the per-pixel steps along x and y, divided by s."""
    H, W = v.shape[0], v.shape[1]
    u0 = np.zeros((H, W), np.float32)
    v0 = np.zeros((H, W), np.float32)
    ud = np.zeros((H, W), np.float64)
    vd = np.zeros((H, W), np.float64)
    hit = np.zeros((H, W), np.bool_)
    for i in range(H):
        for j in range(W):
            dx = R[0, 0] * v[i, j, 0] + R[0, 1] * v[i, j, 1] + R[0, 2] * v[i, j, 2]
            dy = R[1, 0] * v[i, j, 0] + R[1, 1] * v[i, j, 1] + R[1, 2] * v[i, j, 2]
            dz = R[2, 0] * v[i, j, 0] + R[2, 1] * v[i, j, 1] + R[2, 2] * v[i, j, 2]
            if dz == 0.0:
                continue
            lam = -t[2] / dz
            if lam <= 0.0:
                continue
            X = t[0] + lam * dx
            Y = t[1] + lam * dy
            ud[i, j] = ox + ppm * X
            vd[i, j] = oy + ppm * Y
            u0[i, j] = ud[i, j]
            v0[i, j] = vd[i, j]
            hit[i, j] = True
    level = np.zeros((H, W), np.float32)
    for i in range(H):
        for j in range(W):
            if not hit[i, j]:
                continue
            i2 = i + 1 if i + 1 < H and hit[i + 1, j] else i - 1
            j2 = j + 1 if j + 1 < W and hit[i, j + 1] else j - 1
            fp = 1e-9
            if 0 <= i2 < H and hit[i2, j]:
                fp = max(fp, np.hypot(ud[i2, j] - ud[i, j], vd[i2, j] - vd[i, j]))
            if 0 <= j2 < W and hit[i, j2]:
                fp = max(fp, np.hypot(ud[i, j2] - ud[i, j], vd[i, j2] - vd[i, j]))
            lv = np.log2(fp)
            level[i, j] = min(max(lv, 0.0), max_level)
    return u0, v0, hit, level


def render_board_view(
    spec: BoardSpec,
    lens: LensModel,
    T_cam_board: F64,
    *,
    supersample: int = 3,
    background: float = 90.0,
    blur_sigma_px: float = 0.0,
    noise_sigma: float = 0.0,
    rng: np.random.Generator | None = None,
) -> NDArray[np.uint8]:
    """Greyscale uint8 image ``(H, W)`` of the board at ``T_cam_board`` (board frame ->
    camera frame, mm), seen through ``lens``. ``blur_sigma_px`` is a Gaussian optical
    blur; ``noise_sigma`` is Gaussian noise in grey levels."""
    pyr = _pyramid(spec)
    v = _subpixel_rays(lens, supersample)
    T_board_cam = np.linalg.inv(np.asarray(T_cam_board, dtype=np.float64))
    ox, oy = spec.origin_px
    u0, v0, hit, level = _board_hits(
        v,
        T_board_cam[:3, :3],
        T_board_cam[:3, 3],
        ox,
        oy,
        spec.px_per_mm,
        supersample,
        len(pyr) - 1,
    )
    lo = np.floor(level).astype(np.int64)
    frac = (level - lo).astype(np.float32)
    out = np.zeros(u0.shape, np.float32)
    for L in range(int(lo.min()), min(int(lo.max()) + 2, len(pyr))):
        wL = np.where(lo == L, 1.0 - frac, 0.0) + np.where(
            np.minimum(lo + 1, len(pyr) - 1) == L, frac, 0.0
        )
        if not (wL > 0).any():
            continue
        k = np.float32(2.0**L)
        mx = (u0 - (k - 1) / 2) / k
        my = (v0 - (k - 1) / 2) / k
        sampled = cv2.remap(
            pyr[L], mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=background
        )
        out += wL.astype(np.float32) * sampled
    out = np.where(hit, out, np.float32(background))
    w, h = lens.imagersize
    s = supersample
    img = out.reshape(h, s, w, s).mean(axis=(1, 3))
    if blur_sigma_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur_sigma_px)
    if noise_sigma > 0:
        g = rng if rng is not None else np.random.default_rng(0)
        img = img + g.normal(0.0, noise_sigma, img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def true_corners(spec: BoardSpec, lens: LensModel, T_cam_board: F64) -> F64:
    """(Ny, Nx, 2) exact pixel positions of the inner corners."""
    P = spec.corner_points_mm()
    T = np.asarray(T_cam_board, dtype=np.float64)
    p_cam = P @ T[:3, :3].T + T[:3, 3]
    return np.asarray(lens.project(p_cam), dtype=np.float64)


def T_from_rt(rt: F64) -> F64:
    """4x4 from an OpenCV/mrcal ``rt`` (Rodrigues rotation then translation)."""
    R, _ = cv2.Rodrigues(np.asarray(rt[:3], dtype=np.float64))
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = rt[3:6]
    return T


def rt_from_T(T: F64) -> F64:
    r, _ = cv2.Rodrigues(np.asarray(T[:3, :3], dtype=np.float64))
    return np.asarray(np.concatenate([r.ravel(), T[:3, 3]]), dtype=np.float64)


def look_at_board(
    spec: BoardSpec,
    distance_mm: float,
    yaw_deg: float = 0.0,
    pitch_deg: float = 0.0,
    roll_deg: float = 0.0,
    offset_mm: tuple[float, float] = (0.0, 0.0),
) -> F64:
    """``T_cam_board`` for a camera ``distance_mm`` from the board centre, looking at the
    point ``offset_mm`` from the centre, with the board turned by yaw (about its y axis),
    pitch (about x) and roll (about the optical axis) in degrees."""
    w, h = spec.size_mm
    c = np.array([w / 2 + offset_mm[0], h / 2 + offset_mm[1], 0.0])
    ry, rp, rr = np.deg2rad([yaw_deg, pitch_deg, roll_deg])
    Ry = cv2.Rodrigues(np.array([0.0, ry, 0.0]))[0]
    Rx = cv2.Rodrigues(np.array([rp, 0.0, 0.0]))[0]
    Rz = cv2.Rodrigues(np.array([0.0, 0.0, rr]))[0]
    R = Rz @ Rx @ Ry  # board axes in the camera frame
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.array([0.0, 0.0, distance_mm]) - R @ c
    return T


def calibration_poses(
    spec: BoardSpec,
    lens: LensModel,
    n: int,
    distance_mm: float,
    *,
    max_tilt_deg: float = 40.0,
    seed: int = 0,
    min_visible: float = 0.85,
) -> list[F64]:
    """``n`` board poses ``T_cam_board`` as a calibration wants them: tilted up to
    ``max_tilt_deg``, centred over a jittered grid of imager positions (corners
    included), keeping at least ``min_visible`` of the corners in view."""
    rng = np.random.default_rng(seed)
    w, h = lens.imagersize
    out: list[F64] = []
    g = max(2, int(np.ceil(np.sqrt(n))))
    targets = [((i + 0.5) / g, (j + 0.5) / g) for j in range(g) for i in range(g)]
    rng.shuffle(targets)
    k = 0
    tries = 0
    while len(out) < n and tries < 50 * n:
        tries += 1
        tx, ty = targets[k % len(targets)]
        tx = np.clip(tx + rng.uniform(-0.1, 0.1), 0.1, 0.9)
        ty = np.clip(ty + rng.uniform(-0.1, 0.1), 0.1, 0.9)
        # Tilt of the board normal away from the optical axis, in a random direction.
        tilt = max_tilt_deg * np.sqrt(rng.uniform(0.1, 1.0))
        phi = rng.uniform(0, 2 * np.pi)
        yaw, pitch = tilt * np.cos(phi), tilt * np.sin(phi)
        roll = rng.uniform(-20, 20)
        dist = distance_mm * rng.uniform(0.85, 1.2)
        T = look_at_board(spec, dist, yaw, pitch, roll)
        ray = lens.unproject(np.array([tx * w, ty * h]))
        ray = ray / ray[2]
        # Move the board so its centre lies on that pixel's ray at the same depth.
        T[:3, 3] += np.array([ray[0] * dist, ray[1] * dist, 0.0])
        q = true_corners(spec, lens, T)
        p_cam = spec.corner_points_mm() @ T[:3, :3].T + T[:3, 3]
        inside = (
            (p_cam[..., 2] > 0)
            & (q[..., 0] > 2)
            & (q[..., 0] < w - 3)
            & (q[..., 1] > 2)
            & (q[..., 1] < h - 3)
        )
        if inside.mean() >= min_visible:
            out.append(T)
            k += 1
    return out

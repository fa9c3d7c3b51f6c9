"""ChArUco corner detection into mrcal's observation layout, and ``corners.vnl``.

Conventions
-----------
* Pixel ``(0, 0)`` is the *centre* of the top-left pixel (mrcal's and OpenCV's
  ``cornerSubPix`` convention); a chessboard edge between pixel columns 9 and 10 is at
  ``x = 9.5``. Tested against exact synthetic renders.
* One observation is a ``(Ny, Nx, 3)`` float64 grid of ``(x, y, weight)`` per inner corner,
  in the corner order of :mod:`._board` (row along y, column along x). Found corners have
  weight 1; missing ones have ``x = y = -1`` and weight ``-1`` (mrcal ignores weight < 0).
* ``corners.vnl`` has the columns ``# filename x y level`` that ``mrcal-calibrate-cameras
  --corners-cache`` reads: level 0 (weight 1) for found corners, ``- - -`` for missing ones,
  and a single ``filename - - -`` row for an image without a board (as mrgingham writes).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from lightslab.lightfield import F64, LightslabError

from ._board import BoardSpec

#: Fewest corners for an observation to be worth keeping (a homography needs 4; mrcal
#: wants a few more to constrain the board pose).
MIN_CORNERS = 8


class DetectionError(LightslabError, ValueError):
    """No usable board in an image; the message names the image and says why."""


@dataclass(frozen=True)
class BoardDetection:
    """Corners found in one image. ``grid`` is mrcal's ``(Ny, Nx, 3)`` observation."""

    source: str
    grid: F64
    imagersize: tuple[int, int]
    n_markers: int

    @property
    def n_corners(self) -> int:
        return int((self.grid[..., 2] > 0).sum())


def _as_grey(image: NDArray[np.generic], source: str) -> NDArray[np.uint8]:
    img: NDArray[Any] = np.asarray(image)
    if img.ndim == 3 and img.shape[2] in (3, 4):
        img = cv2.cvtColor(img[..., :3], cv2.COLOR_RGB2GRAY)
    if img.ndim != 2:
        raise DetectionError(f"{source}: expected a greyscale or RGB image, got shape {img.shape}")
    if img.dtype != np.uint8:
        if np.issubdtype(img.dtype, np.floating) and img.max() <= 1.0:
            img = img * 255.0
        elif img.dtype == np.uint16:
            img = img / 257.0
        img = np.clip(img, 0, 255).astype(np.uint8)
    return np.ascontiguousarray(img, dtype=np.uint8)


def _detector(spec: BoardSpec) -> cv2.aruco.CharucoDetector:
    params = cv2.aruco.DetectorParameters()
    # AprilTag dictionaries are dense; sub-pixel marker corners improve the interpolated
    # ChArUco corner seeds that cornerSubPix then refines.
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    charuco = cv2.aruco.CharucoParameters()
    charuco.minMarkers = 2
    charuco.tryRefineMarkers = True
    # checkMarkers rejects whole boards cut by the image edge; gross corner errors are
    # caught by the neighbourhood check below instead.
    charuco.checkMarkers = False
    return cv2.aruco.CharucoDetector(spec.cv_board, charuco, params)


def detect_corners(
    image: NDArray[np.generic],
    spec: BoardSpec,
    source: str = "<image>",
    subpix_half_window: int | None = None,
) -> BoardDetection:
    """Find the board's inner corners with ``CharucoDetector`` (sub-pixel refined).

    The detector interpolates each corner from its neighbouring markers and refines it
    with ``cornerSubPix``; on exact renders (30 px squares, marker 0.7 of a square) this
    measured 0.04 px rms with no bias, better than a second ``cornerSubPix`` pass
    (``subpix_half_window``), which is kept for unusual optics.

    Raises :class:`DetectionError` naming ``source`` when no board is found, when the
    markers seen do not belong to ``spec`` (wrong board definition), or when fewer than
    :data:`MIN_CORNERS` corners are found.
    """
    grey = _as_grey(image, source)
    det = _detector(spec)
    cc, ci, _marker_corners, mi = det.detectBoard(grey)
    n_markers = 0 if mi is None else len(mi)
    n_board_ids = len(spec.cv_board.getIds())
    if mi is None or n_markers == 0:
        # Markers of the right family but not on this board mean a wrong board.yaml.
        aruco = cv2.aruco.ArucoDetector(
            spec.cv_board.getDictionary(), cv2.aruco.DetectorParameters()
        )
        _, any_ids, _ = aruco.detectMarkers(grey)
        if any_ids is not None and len(any_ids) >= 4:
            raise DetectionError(
                f"{source}: {len(any_ids)} {spec.dictionary} markers found but none belong to the "
                f"board in board.yaml ({spec.squares[0]} x {spec.squares[1]} squares, ids "
                f"0..{n_board_ids - 1}); wrong board definition?"
            )
        raise DetectionError(f"{source}: no board found (no {spec.dictionary} markers detected)")
    foreign_ids = np.asarray(mi).ravel()
    foreign_ids = foreign_ids[foreign_ids >= n_board_ids]
    if len(foreign_ids) >= max(2, 0.25 * n_markers):
        raise DetectionError(
            f"{source}: {len(foreign_ids)} of {n_markers} markers have ids beyond this board's "
            f"0..{n_board_ids - 1}; the image shows a different board than board.yaml "
            f"({spec.squares[0]} x {spec.squares[1]} squares): wrong board definition?"
        )
    if cc is None or ci is None or len(ci) < MIN_CORNERS:
        n = 0 if ci is None else len(ci)
        aruco = cv2.aruco.ArucoDetector(
            spec.cv_board.getDictionary(), cv2.aruco.DetectorParameters()
        )
        _, any_ids, _ = aruco.detectMarkers(grey)
        foreign = 0 if any_ids is None else int((any_ids.ravel() >= n_board_ids).sum())
        if foreign > 0:
            raise DetectionError(
                f"{source}: {foreign} markers with ids beyond this board's 0..{n_board_ids - 1}; "
                f"the image shows a different board than board.yaml "
                f"({spec.squares[0]} x {spec.squares[1]} squares)"
            )
        raise DetectionError(
            f"{source}: only {n} board corners found ({n_markers} markers); need {MIN_CORNERS}"
        )
    pts = cc.reshape(-1, 2).astype(np.float64)
    ids = ci.ravel().astype(np.int64)
    if subpix_half_window is not None:
        # CharucoDetector already runs cornerSubPix with a window sized from the corner
        # spacing (measured best on exact renders); an explicit window is for odd optics.
        crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4)
        half = int(subpix_half_window)
        seed = pts.astype(np.float32).reshape(-1, 1, 2)
        refined = cv2.cornerSubPix(grey, seed.copy(), (half, half), (-1, -1), crit)
        refined = refined.reshape(-1, 2).astype(np.float64)
        # cornerSubPix can walk off a corner cut by the image edge; keep the seed there.
        moved = np.linalg.norm(refined - pts, axis=1) > 0.5 * half
        refined[moved] = pts[moved]
        pts = refined
    refined = pts
    ny, nx = spec.corners_shape
    grid = np.full((ny, nx, 3), -1.0)
    r, c = ids // nx, ids % nx
    grid[r, c, 0] = refined[:, 0]
    grid[r, c, 1] = refined[:, 1]
    grid[r, c, 2] = 1.0
    _reject_inconsistent(grid)
    h, w = grey.shape
    if (grid[..., 2] > 0).sum() < MIN_CORNERS:
        raise DetectionError(
            f"{source}: fewer than {MIN_CORNERS} consistent board corners ({n_markers} markers)"
        )
    return BoardDetection(source=source, grid=grid, imagersize=(w, h), n_markers=n_markers)


def _reject_inconsistent(grid: F64, rel_tol: float = 0.15, radius: int = 2) -> int:
    """Weight out corners that disagree with a homography fitted to their grid
    neighbourhood (``radius`` corners each way, itself excluded) by more than ``rel_tol``
    of the local corner spacing: mis-assigned or mis-refined corners. Removes the worst
    first and repeats. Returns how many were removed."""
    ny, nx = grid.shape[:2]
    removed = 0
    while True:
        ok = grid[..., 2] > 0
        worst, worst_ratio = None, rel_tol
        for r, c in np.argwhere(ok):
            r0, r1 = max(0, r - radius), min(ny, r + radius + 1)
            c0, c1 = max(0, c - radius), min(nx, c + radius + 1)
            sub = ok[r0:r1, c0:c1].copy()
            sub[r - r0, c - c0] = False
            if sub.sum() < 5:
                continue
            rr, cc = np.nonzero(sub)
            src = np.stack([cc + c0, rr + r0], -1).astype(np.float64)
            dst = grid[rr + r0, cc + c0, :2]
            Hm, _ = cv2.findHomography(src, dst, 0)
            if Hm is None:
                continue
            pred = Hm @ np.array([c, r, 1.0])
            pred = pred[:2] / pred[2]
            # local spacing: mean distance between grid-adjacent neighbours in the window
            d = np.linalg.norm(
                (Hm @ np.array([c + 1, r, 1.0]))[:2] / (Hm @ np.array([c + 1, r, 1.0]))[2] - pred
            )
            err = float(np.linalg.norm(grid[r, c, :2] - pred))
            ratio = err / max(d, 1e-9)
            if ratio > worst_ratio:
                worst, worst_ratio = (r, c), ratio
        if worst is None:
            return removed
        grid[worst[0], worst[1]] = (-1.0, -1.0, -1.0)
        removed += 1


def read_image(path: str | Path) -> NDArray[np.uint8]:
    """Read an image file as greyscale uint8; raises :class:`DetectionError` naming it."""
    p = Path(path)
    if not p.is_file():
        raise DetectionError(f"{p}: no such image file")
    img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise DetectionError(f"{p}: unreadable image (not a format OpenCV can decode)")
    return np.asarray(img, dtype=np.uint8)


def detect_images(
    paths: Sequence[str | Path], spec: BoardSpec, progress: bool = True
) -> tuple[list[BoardDetection], list[str]]:
    """Detect the board in every image. Returns ``(detections, errors)``: an image that
    cannot be read or has no board adds one line to ``errors`` (naming it) and the rest go
    on."""
    from tqdm import tqdm

    detections: list[BoardDetection] = []
    errors: list[str] = []
    sizes: dict[tuple[int, int], str] = {}
    for path in tqdm(list(paths), desc="detecting corners", disable=not progress, unit="img"):
        try:
            img = read_image(path)
            d = detect_corners(img, spec, source=str(path))
        except DetectionError as exc:
            errors.append(str(exc))
            continue
        if sizes and d.imagersize not in sizes:
            first = next(iter(sizes.items()))
            errors.append(
                f"{path}: image size {d.imagersize} differs from {first[0]} of {first[1]}; "
                "one camera per calibration, skipped"
            )
            continue
        sizes.setdefault(d.imagersize, str(path))
        detections.append(d)
    return detections, errors


def observations_array(detections: Iterable[BoardDetection]) -> F64:
    """Stack detections into mrcal's ``observations_board`` (Nobs, Ny, Nx, 3)."""
    return np.stack([d.grid for d in detections]).astype(np.float64)


def write_corners_vnl(
    path: str | Path, detections: Sequence[BoardDetection], failed: Sequence[str] = ()
) -> Path:
    """Write ``corners.vnl`` for ``mrcal-calibrate-cameras --corners-cache``.

    ``failed`` lists image names without a board; they get a single ``- - -`` row.
    Filenames must not contain whitespace (vnlog fields are whitespace-separated).
    """
    p = Path(path)
    lines = ["# filename x y level"]
    for d in detections:
        name = d.source
        if any(ch.isspace() for ch in name):
            raise DetectionError(f"{name}: filenames in corners.vnl cannot contain whitespace")
        g = d.grid.reshape(-1, 3)
        for x, y, w in g:
            lines.append(f"{name} {x:.4f} {y:.4f} 0" if w > 0 else f"{name} - - -")
    for name in failed:
        lines.append(f"{name} - - -")
    p.write_text("\n".join(lines) + "\n")
    return p

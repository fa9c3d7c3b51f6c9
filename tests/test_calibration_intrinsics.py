"""mrcal lens calibration against a known true lens (exact synthetic renders)."""

from __future__ import annotations

from pathlib import Path

import cv2
import mrcal
import numpy as np
import pytest
from typer.testing import CliRunner

from lightslab.calibration import (
    BoardDetection,
    BoardSpec,
    CalibrationError,
    IntrinsicsResult,
    LensModel,
    calibrate_intrinsics,
    calibration_poses,
    detect_corners,
    look_at_board,
    render_board_view,
    true_corners,
    write_board,
)
from lightslab.cli import app

SPEC = BoardSpec(squares=(10, 7), square_mm=20.0, marker_mm=14.0, px_per_mm=10.0)
TRUE = LensModel.opencv8(
    np.array([[450.0, 0, 319.3], [0, 452.0, 241.2], [0, 0, 1]]),
    [-0.25, 0.08, 0.001, -0.0005, -0.01, 0, 0, 0],
    640,
    480,
)
DIST_MM = 500.0  # the st plane's distance


@pytest.fixture(scope="module")
def images() -> list[np.ndarray]:
    poses = calibration_poses(SPEC, TRUE, 20, 210.0, seed=1)
    return [
        render_board_view(
            SPEC, TRUE, T, supersample=2, noise_sigma=1.0, rng=np.random.default_rng(i)
        )
        for i, T in enumerate(poses)
    ]


@pytest.fixture(scope="module")
def detections(images: list[np.ndarray]) -> list[BoardDetection]:
    return [detect_corners(img, SPEC, source=f"img{i:02d}.png") for i, img in enumerate(images)]


def hull_mask(dets: list[BoardDetection], q: np.ndarray) -> np.ndarray:
    """Grid points inside the convex hull of all observed corners (where data exists)."""
    pts = np.concatenate([d.grid[d.grid[..., 2] > 0][:, :2] for d in dets]).astype(np.float32)
    hull = cv2.convexHull(pts)
    flat = [
        cv2.pointPolygonTest(hull, (float(x), float(y)), False) >= 0 for x, y in q.reshape(-1, 2)
    ]
    return np.array(flat).reshape(q.shape[:2])


def diff_vs_truth(res: IntrinsicsResult) -> np.ndarray:
    """|projection difference| fitted vs true model at the st distance, over the grid
    (mrcal.projection_diff: the implied camera-frame transform is fitted, as mrcal does)."""
    difflen, *_ = mrcal.projection_diff(
        [res.model, TRUE.to_cameramodel()],
        distance=DIST_MM,
        gridn_width=res.grid_q.shape[1],
        use_uncertainties=False,
    )
    return np.asarray(difflen)


def test_opencv8_recovers_true_lens(detections: list[BoardDetection], tmp_path: Path) -> None:
    res = calibrate_intrinsics(detections, SPEC, "opencv8", distance_mm=DIST_MM)
    s = res.summary()
    assert res.lens.lensmodel == "LENSMODEL_OPENCV8"
    f_err = np.abs(res.lens.fxy / TRUE.fxy - 1)
    assert f_err.max() < 0.002, f_err  # 0.2 % in focal length
    assert s["rms_px"] < 0.15
    inside = hull_mask(detections, res.grid_q)
    assert inside.mean() > 0.6
    diff = diff_vs_truth(res)[inside]
    unc = res.uncertainty_px[inside]
    diff_rms = float(np.sqrt((diff**2).mean()))
    unc_rms = float(np.sqrt((unc**2).mean()))
    assert diff_rms < 0.2 and diff.max() < 0.3
    assert 1 / 3 < diff_rms / unc_rms < 3, (diff_rms, unc_rms)
    assert res.cross_validation_px is not None
    assert float(np.median(res.cross_validation_px[inside])) < 0.2
    p = res.save(tmp_path / "cam.cameramodel")
    back = LensModel.from_cameramodel(p)
    np.testing.assert_allclose(back.intrinsics, res.lens.intrinsics)


def test_splined_model(detections: list[BoardDetection]) -> None:
    res = calibrate_intrinsics(
        detections, SPEC, "splined", distance_mm=DIST_MM, cross_validate=False
    )
    assert res.lens.lensmodel.startswith("LENSMODEL_SPLINED_STEREOGRAPHIC_")
    inside = hull_mask(detections, res.grid_q)
    diff = diff_vs_truth(res)[inside]
    unc = res.uncertainty_px[inside]
    diff_rms = float(np.sqrt((diff**2).mean()))
    unc_rms = float(np.sqrt((unc**2).mean()))
    assert diff_rms < 0.2, diff_rms
    assert 1 / 3 < diff_rms / unc_rms < 3, (diff_rms, unc_rms)


def test_uncertainty_agrees_with_error_for_iid_corner_noise() -> None:
    """mrcal's uncertainty assumes independent corner noise: with exact corners + N(0, s),
    the rms true projection error over several noise draws and the reported 1-sigma agree
    within a factor 3 (one draw alone is too noisy a test: the error field has few
    degrees of freedom)."""
    poses = calibration_poses(SPEC, TRUE, 20, 210.0, seed=4)
    truth = [true_corners(SPEC, TRUE, T) for T in poses]
    diffs, uncs = [], []
    for trial in range(5):
        rng = np.random.default_rng(100 + trial)
        dets = []
        for i, tc in enumerate(truth):
            q = tc + rng.normal(0, 0.15, tc.shape)
            ok = (q[..., 0] > 0) & (q[..., 0] < 639) & (q[..., 1] > 0) & (q[..., 1] < 479)
            g = np.concatenate([q, np.where(ok, 1.0, -1.0)[..., None]], -1)
            g[~ok, :2] = -1
            dets.append(BoardDetection(f"c{i}", g, (640, 480), 0))
        res = calibrate_intrinsics(
            dets,
            SPEC,
            "opencv8",
            distance_mm=DIST_MM,
            cross_validate=False,
            outlier_rejection=False,
        )
        inside = hull_mask(dets, res.grid_q)
        diffs.append(diff_vs_truth(res)[inside])
        uncs.append(res.uncertainty_px[inside])
    diff_rms = float(np.sqrt(np.mean(np.concatenate(diffs) ** 2)))
    unc_rms = float(np.sqrt(np.mean(np.concatenate(uncs) ** 2)))
    assert 1 / 3 < diff_rms / unc_rms < 3, (diff_rms, unc_rms)


@pytest.mark.stability
def test_fronto_parallel_only_is_ill_conditioned(record_error) -> None:
    """Bound: fronto-parallel views only are refused as ill-conditioned, saying to add views."""
    dets = []
    for i, off in enumerate([(-60, -40), (60, -40), (-60, 40), (60, 40), (0, 0), (30, 10)]):
        T = look_at_board(SPEC, 230.0 + 10 * i, 0.0, 0.0, 3.0 * i, offset_mm=off)
        q = true_corners(SPEC, TRUE, T)
        ok = (q[..., 0] > 0) & (q[..., 0] < 639) & (q[..., 1] > 0) & (q[..., 1] < 479)
        g = np.concatenate([q, np.where(ok, 1.0, -1.0)[..., None]], -1)
        dets.append(BoardDetection(f"fp{i}.png", g, (640, 480), 0))
    with record_error.refused("fronto-parallel board views only", CalibrationError,
                              r"fronto-parallel.*add views"):
        calibrate_intrinsics(dets, SPEC, "opencv8", cross_validate=False)


@pytest.mark.stability
def test_too_few_images(record_error) -> None:
    """Bound: no images is refused, saying how many are needed."""
    with record_error.refused("no calibration images", CalibrationError, "need at least"):
        calibrate_intrinsics([], SPEC)


def test_cli_intrinsics_skips_bad_images(images: list[np.ndarray], tmp_path: Path) -> None:
    _, yml = write_board(SPEC, tmp_path / "board.png")
    paths = []
    for i, img in enumerate(images[:12]):
        p = tmp_path / f"cal{i:02d}.png"
        cv2.imwrite(str(p), img)
        paths.append(str(p))
    (tmp_path / "broken.png").write_bytes(b"\x89PNG garbage")
    cv2.imwrite(str(tmp_path / "empty.png"), np.full((480, 640), 90, np.uint8))
    paths += [str(tmp_path / "broken.png"), str(tmp_path / "empty.png")]
    out = tmp_path / "cam.cameramodel"
    r = CliRunner().invoke(
        app,
        [
            "calibrate",
            "intrinsics",
            *paths,
            "--board",
            str(yml),
            "--out",
            str(out),
            "--corners",
            str(tmp_path / "corners.vnl"),
        ],
    )
    assert r.exit_code == 0, r.output
    text = " ".join(r.output.split())  # rich wraps long lines
    assert "broken.png: unreadable" in text
    assert "empty.png: no board found" in text
    assert "RMS reprojection error" in text
    assert out.is_file() and out.with_suffix(".png").is_file()
    assert (tmp_path / "corners.vnl").is_file()
    lens = LensModel.from_cameramodel(out)
    assert np.abs(lens.fxy / TRUE.fxy - 1).max() < 0.005


def test_cli_intrinsics_wrong_board_definition(images: list[np.ndarray], tmp_path: Path) -> None:
    _, yml = write_board(
        BoardSpec(squares=(6, 5), square_mm=20.0, marker_mm=14.0), tmp_path / "board.png"
    )
    p = tmp_path / "a.png"
    cv2.imwrite(str(p), images[0])
    r = CliRunner().invoke(
        app,
        [
            "calibrate",
            "intrinsics",
            str(p),
            "--board",
            str(yml),
            "--out",
            str(tmp_path / "c.cameramodel"),
        ],
    )
    assert r.exit_code == 2
    assert "a.png" in r.output and "board" in r.output

"""Boards, board.yaml, detection into mrcal's layout, corners.vnl, bad input."""

from __future__ import annotations

from pathlib import Path

import cv2
import mrcal
import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from lightslab.calibration import (
    BoardError,
    BoardSpec,
    DetectionError,
    LensModel,
    detect_corners,
    detect_images,
    load_board,
    look_at_board,
    render_board_view,
    true_corners,
    write_board,
    write_corners_vnl,
)
from lightslab.cli import app

SPEC = BoardSpec(squares=(10, 7), square_mm=20.0, marker_mm=14.0, px_per_mm=10.0)
LENS = LensModel.opencv8(
    np.array([[450.0, 0, 319.3], [0, 452.0, 241.2], [0, 0, 1]]),
    [-0.25, 0.08, 0.001, -0.0005, -0.01, 0, 0, 0],
    640,
    480,
)


def test_board_cli_writes_png_pdf_and_yaml(tmp_path: Path) -> None:
    r = CliRunner().invoke(
        app,
        [
            "board",
            "--squares",
            "14",
            "10",
            "--square-mm",
            "20",
            "--out",
            str(tmp_path / "board.pdf"),
        ],
    )
    assert r.exit_code == 0, r.output
    d = yaml.safe_load((tmp_path / "board.yaml").read_text())
    assert d["dictionary"] == "DICT_APRILTAG_36h11"
    assert d["squares"] == [14, 10]
    assert d["square_mm"] == 20.0 and d["marker_mm"] == 14.0
    assert d["px_per_mm"] == 10.0
    assert d["origin_px"] == [149.5, 149.5]
    # PDF at true scale: the page is the PNG at px_per_mm
    pdf = (tmp_path / "board.pdf").read_bytes()
    assert b"MediaBox" in pdf
    import re

    box = [float(v) for v in re.search(rb"MediaBox\s*\[([^\]]+)\]", pdf).group(1).split()]  # type: ignore[union-attr]
    w_pt, h_pt = box[2] - box[0], box[3] - box[1]
    img = cv2.imread(str(tmp_path / "board.png"), cv2.IMREAD_GRAYSCALE)
    assert img is not None
    np.testing.assert_allclose(
        [w_pt / 72 * 25.4, h_pt / 72 * 25.4], [img.shape[1] / 10, img.shape[0] / 10], rtol=1e-3
    )
    assert load_board(tmp_path / "board.yaml").squares == (14, 10)


def test_board_point_to_png_pixel(tmp_path: Path) -> None:
    """Board point (X, Y) mm lies at origin_px + px_per_mm * (X, Y), pixel centres at
    integers: the first square's edge is between pixel columns margin-1 and margin."""
    png, yml = write_board(SPEC, tmp_path / "board.png")
    d = yaml.safe_load(yml.read_text())
    img = cv2.imread(str(png), cv2.IMREAD_GRAYSCALE)
    assert img is not None
    o = np.array(d["origin_px"])
    ppm = d["px_per_mm"]
    # The board's top-left square is black and spans X, Y in [0, 20] mm.
    x0, y0 = o + ppm * np.array([0.0, 0.0])  # = 149.5: the edge between pixels 149 and 150
    assert img[int(y0 + 5), int(np.floor(x0))] == 255 and img[int(y0 + 5), int(np.ceil(x0))] == 0
    x1, _ = o + ppm * np.array([20.0, 0.0])  # right edge of the first square
    assert img[int(y0 + 5), int(np.floor(x1))] == 0 and img[int(y0 + 5), int(np.ceil(x1))] == 255
    # Detected corners in the PNG itself land on origin_px + px_per_mm * corner_mm.
    det = detect_corners(img, SPEC, source=str(png))
    m = det.grid[..., 2] > 0
    expected = SPEC.board_mm_to_png_px(SPEC.corner_points_mm()[..., :2])
    assert m.sum() == m.size
    np.testing.assert_allclose(det.grid[..., :2][m], expected[m], atol=0.05)


def test_detection_pixel_centre_convention_on_exact_renders() -> None:
    """mrcal's convention: (0, 0) is the centre of the top-left pixel. Detections on exact
    renders have no half-pixel bias and ~0.05 px rms error."""
    errs = []
    for yaw, pitch, roll in ((0, 0, 0), (30, 10, 5), (-25, -20, 10)):
        T = look_at_board(SPEC, 230.0, yaw, pitch, roll)
        img = render_board_view(SPEC, LENS, T, supersample=2, noise_sigma=1.0)
        det = detect_corners(img, SPEC)
        assert det.grid.shape == (6, 9, 3)
        m = det.grid[..., 2] > 0
        assert m.sum() >= 45
        assert (det.grid[~m] == -1).all()
        errs.append(det.grid[..., :2][m] - true_corners(SPEC, LENS, T)[m])
    e = np.concatenate(errs)
    assert np.abs(e.mean(axis=0)).max() < 0.03  # a half-pixel convention error would be 0.5
    assert np.sqrt((e**2).mean()) < 0.12


def test_board_half_out_of_frame_and_blurred() -> None:
    T = look_at_board(SPEC, 230.0, 10, 0, 0, offset_mm=(-150.0, 0.0))  # board centre far right
    img = render_board_view(SPEC, LENS, T, supersample=2)
    det = detect_corners(img, SPEC)
    tc = true_corners(SPEC, LENS, T)
    in_frame = (tc[..., 0] > 0) & (tc[..., 0] < 639)
    assert 0.3 < in_frame.mean() < 0.8  # really cut by the frame
    m = det.grid[..., 2] > 0
    assert m.sum() >= 10 and not (m & ~in_frame).any()
    assert np.abs(det.grid[..., :2][m] - tc[m]).max() < 0.5
    # blurred (Gaussian defocus, sigma 1.2 px ~ a third of a marker bit): still found and
    # accurate (a symmetric blur does not move a saddle point)
    T = look_at_board(SPEC, 230.0, 20, 10, 0)
    img = render_board_view(SPEC, LENS, T, supersample=2, blur_sigma_px=1.2, noise_sigma=1.0)
    det = detect_corners(img, SPEC)
    m = det.grid[..., 2] > 0
    e = det.grid[..., :2][m] - true_corners(SPEC, LENS, T)[m]
    assert m.sum() >= 30 and np.sqrt((e**2).mean()) < 0.2


def test_no_board_wrong_board_unreadable(tmp_path: Path) -> None:
    blank = np.full((480, 640), 128, np.uint8)
    with pytest.raises(DetectionError, match=r"blank\.png: no board found"):
        detect_corners(blank, SPEC, source="blank.png")
    # an image of a 10x7 board checked against a 6x5 definition (ids beyond its range)
    other = BoardSpec(squares=(6, 5), square_mm=20.0, marker_mm=14.0)
    img = render_board_view(SPEC, LENS, look_at_board(SPEC, 230.0), supersample=2)
    with pytest.raises(DetectionError, match=r"other\.png: .*(different board|wrong board)"):
        detect_corners(img, other, source="other.png")
    # detect_images: bad files are named and skipped, the rest go on
    good = tmp_path / "good.png"
    cv2.imwrite(str(good), img)
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"not a png")
    dets, errors = detect_images([good, bad, tmp_path / "missing.png"], SPEC, progress=False)
    assert len(dets) == 1 and len(errors) == 2
    assert "bad.png: unreadable image" in errors[0]
    assert "missing.png: no such image file" in errors[1]


def test_bad_board_yaml(tmp_path: Path) -> None:
    p = tmp_path / "board.yaml"
    p.write_text("dictionary: DICT_APRILTAG_36h11\nsquares: [14, 10]\n")
    with pytest.raises(BoardError, match=r"board.yaml:1:1: square_mm: Field required; .*"
                       r"board.yaml:1:1: marker_mm: Field required$"):
        load_board(p)
    p.write_text("squares: [14, 10\n")
    with pytest.raises(BoardError, match=r"board.yaml:\d+:\d+: YAML syntax error"):
        load_board(p)
    p.write_text(
        "dictionary: DICT_APRILTAG_36h11\nsquares: [14, 10]\nsquare_mm: 20\nmarker_mm: 25\n"
    )
    with pytest.raises(BoardError, match="marker_mm < square_mm"):
        load_board(p)
    with pytest.raises(BoardError, match="no such board file"):
        load_board(tmp_path / "nope.yaml")


def test_corners_vnl_is_read_by_mrcal(tmp_path: Path) -> None:
    dets = []
    for i, yaw in enumerate((0, 25)):
        img = render_board_view(SPEC, LENS, look_at_board(SPEC, 230.0, yaw, 5), supersample=2)
        name = f"img{i}.png"
        cv2.imwrite(str(tmp_path / name), img)
        dets.append(detect_corners(img, SPEC, source=name))
    vnl = write_corners_vnl(tmp_path / "corners.vnl", dets, failed=["empty.png"])
    obs, _, _ = mrcal.compute_chessboard_corners(
        9, 6, globs_per_camera=("*.png",), corners_cache_vnl=str(vnl), jobs=-1
    )
    assert obs.shape == (2, 6, 9, 3)
    for d, o in zip(dets, obs, strict=True):
        m = d.grid[..., 2] > 0
        np.testing.assert_allclose(o[m][:, :2], d.grid[m][:, :2], atol=1e-4)
        assert (o[~m][:, 2] < 0).all()

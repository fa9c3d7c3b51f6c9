"""Ideal light slabs by sheared perspective (paper fig. 5), turntable orientations, and
flying a slab: the viewer's novel view against MuJoCo's ground truth."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage

from lightslab.lightfield import LightField, PinholeCamera, camera_uvst, look_at
from lightslab.simulation import (
    ObjectConfig,
    RigConfig,
    SceneConfig,
    SimRig,
    SlabPlacement,
    load_scene,
    render_ground_truth_view,
    render_ideal_slab,
    render_slab_image,
    sheared_camera,
    slab_for_rig,
)

REPO = Path(__file__).resolve().parents[1]
DEFAULT_SCENE = REPO / "configs" / "scenes" / "default.yaml"
ST_CORNERS = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])


@pytest.fixture(scope="module")
def default_rig() -> Iterator[SimRig]:
    rig = SimRig(DEFAULT_SCENE, max_frame_px=256)
    yield rig
    rig.close()


def test_sheared_camera_maps_st_onto_image_exactly(default_rig: SimRig) -> None:
    slab = slab_for_rig(default_rig, (4, 3), (48, 40))
    for uv in ([0.0, 0.0], [1.0, 1.0], [0.3, 0.8]):
        cam = sheared_camera(slab, uv)
        assert (cam.width, cam.height) == (48, 40)
        P = slab.st.tex_to_xyzw(ST_CORNERS)
        P = P[:, :3] / P[:, 3:]
        T = np.linalg.inv(cam.T_world_cam)
        pc = P @ T[:3, :3].T + T[:3, 3]
        px = np.c_[cam.fx * pc[:, 0] / pc[:, 2] + cam.cx, cam.fy * pc[:, 1] / pc[:, 2] + cam.cy]
        # (s, t) = (0, 0) is the bottom-left outer corner: t runs up, row 0 at t = 1.
        np.testing.assert_allclose(px, [[-0.5, 39.5], [47.5, 39.5], [47.5, -0.5], [-0.5, -0.5]],
                                   atol=1e-9)
        C = slab.uv.tex_to_xyzw(uv)
        np.testing.assert_allclose(cam.centre, C[:3] / C[3])
        uvst, valid = camera_uvst(cam, slab)
        assert valid.all()
        np.testing.assert_allclose(uvst[..., 0:2], np.broadcast_to(uv, (40, 48, 2)), atol=1e-9)
        idx = slab.st_to_index(uvst[..., 2:])
        ys, xs = np.mgrid[0:40, 0:48]
        np.testing.assert_allclose(idx, np.stack([xs, ys], -1), atol=1e-7)


def test_rendered_st_corners_land_on_image_corners() -> None:
    """Discs on the st plane at known (s, t); the affine st->pixel map fitted to their
    rendered centroids puts the four st corners on the image's corners within 0.1 px."""
    st_pts = np.array([[0.12, 0.1], [0.9, 0.15], [0.85, 0.88], [0.1, 0.9], [0.5, 0.45]])
    size = (250.0, 250.0)
    xz = (st_pts - 0.5) * np.array(size)
    objs = [ObjectConfig(kind="cylinder", pos_mm=(x, 0.0, z), size_mm=(6.0, 0.01),
                         zaxis=(0.0, -1.0, 0.0), rgba=(1, 1, 1, 1), emission=1.0,
                         specular=0.0, on_turntable=False) for x, z in xz]
    scene = SceneConfig(objects=objs, lights=[], surround=False, platter_z_mm=None, ambient=0.0,
                        slab=SlabPlacement(st_size_mm=size))
    rig = SimRig(scene, RigConfig(), max_frame_px=256)
    slab = slab_for_rig(rig, (3, 3), (96, 80))
    want_corners = np.array([[-0.5, 79.5], [95.5, 79.5], [95.5, -0.5], [-0.5, -0.5]])
    for iv, iu in ((0, 0), (2, 2), (0, 2), (1, 1)):
        img = render_slab_image(rig, slab, iv, iu)
        g = img.astype(np.float64).mean(-1)
        labels, n = ndimage.label(g > 0)  # type: ignore[misc]  # scipy stubs
        assert n == len(st_pts)
        c = np.asarray(ndimage.center_of_mass(g, labels, range(1, n + 1)), dtype=np.float64)
        c = c[:, ::-1]
        want = slab.st_to_index(st_pts)
        c = c[np.linalg.norm(c[:, None] - want[None], axis=-1).argmin(axis=0)]
        assert np.abs(c - want).max() < 0.1, (iu, iv, c - want)
        A, *_ = np.linalg.lstsq(np.c_[st_pts, np.ones(len(st_pts))], c, rcond=None)
        corners = np.c_[ST_CORNERS, np.ones(4)] @ A
        err = np.abs(corners - want_corners).max()
        assert err < 0.1, f"uv sample ({iu}, {iv}): st corners off by {err:.3f} px"
    rig.close()


def test_ideal_slab_lightfield_and_store(default_rig: SimRig, tmp_path: Path) -> None:
    from lightslab.lightfield import _store

    lf = render_ideal_slab(default_rig, (2, 2), (32, 24), out=tmp_path / "lf")
    assert isinstance(lf, LightField)
    assert lf.samples[0].shape == (2, 2, 24, 32, 3)
    assert lf.samples[0].std() > 10  # an image, not black
    back = _store.open_lightfield(tmp_path / "lf")
    np.testing.assert_array_equal(np.asarray(back.samples[0]), lf.samples[0])
    assert back.slabs[0].to_dict() == lf.slabs[0].to_dict()
    # Each st image is the sheared camera's ground-truth view.
    cam = sheared_camera(lf.slabs[0], lf.slabs[0].index_to_uv(np.array([1.0, 0.0])))
    np.testing.assert_array_equal(render_ground_truth_view(default_rig, cam), lf.samples[0][0, 1])


def test_turntable_orientations_match_rotated_camera(default_rig: SimRig) -> None:
    """Lights ride the hub: the object at 0/90/180/270 degrees seen from the matching
    rotated camera looks the same (as in the paper's four-slab acquisition)."""
    T0 = look_at([120.0, -480.0, 90.0], [0.0, 0.0, -10.0], up=[0.0, 0.0, 1.0])
    cam0 = PinholeCamera(90.0, 90.0, 47.5, 39.5, 96, 80, T0)
    default_rig.set_joint_positions({"turntable": 0.0})
    ref = render_ground_truth_view(default_rig, cam0).astype(np.float64)
    assert ref.std() > 10
    for deg in (90.0, 180.0, 270.0):
        a = np.radians(deg)
        Rz = np.eye(4)
        Rz[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
        cam = PinholeCamera(90.0, 90.0, 47.5, 39.5, 96, 80, Rz @ T0)
        default_rig.set_joint_positions({"turntable": a})
        img = render_ground_truth_view(default_rig, cam).astype(np.float64)
        diff = np.abs(img - ref)
        assert diff.mean() < 0.5 and np.percentile(diff, 99.5) < 8, (deg, diff.mean())
        # Without turning the object the same camera sees something else.
        default_rig.set_joint_positions({"turntable": 0.0})
        other = render_ground_truth_view(default_rig, cam).astype(np.float64)
        assert np.abs(other - ref).mean() > 5 * max(diff.mean(), 0.2)
    default_rig.set_joint_positions({"turntable": 0.0})


def psnr(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> float:
    mse = float(((a.astype(np.float64) - b.astype(np.float64))[mask] ** 2).mean())
    return 10 * np.log10(255.0**2 / max(mse, 1e-12))


def test_flying_a_slab_psnr_rises_with_uv_density() -> None:
    """A novel view rendered by the viewer from ideal slabs matches MuJoCo's ground truth
    better as the uv sampling densifies."""
    from lightslab.viewer import render_camera

    scene = load_scene(DEFAULT_SCENE).model_copy(update={"slab": SlabPlacement(
        uv_x_mm=(-160.0, 160.0), uv_y_mm=(-120.0, 120.0), st_size_mm=(250.0, 250.0))})
    rig = SimRig(scene, max_frame_px=256)
    # A camera off the uv grid of every density below, on the uv plane, looking inwards.
    eye = np.array([37.0, -500.0, 23.0])
    cam = PinholeCamera(170.0, 170.0, 39.5, 39.5, 80, 80,
                        look_at(eye, [0.0, 0.0, 0.0], up=[0.0, 0.0, 1.0]))
    truth = render_ground_truth_view(rig, cam)
    scores = {}
    for n in (3, 5, 9):
        lf = render_ideal_slab(rig, (n, n), (96, 96))
        _, valid = camera_uvst(cam, lf.slabs[0])
        assert valid.mean() > 0.5
        view = render_camera(lf, cam, mode="uvst")
        scores[n] = psnr(view, truth, valid)
    rig.close()
    print("flying-slab PSNR (dB) by uv samples per axis:",
          {k: round(v, 2) for k, v in scores.items()})
    assert scores[3] < scores[5] < scores[9]
    assert scores[9] > 24.0


def test_aperture_prefilter_blurs_by_the_stereo_disparity() -> None:
    """Paper section 3.1, fig. 8: with an aperture one uv cell wide focused on st, a point
    off the st plane blurs over exactly its disparity between neighbouring uv samples."""
    marker = ObjectConfig(kind="cylinder", pos_mm=(0.0, 200.0, 0.0), size_mm=(4.0, 0.01),
                          zaxis=(0.0, -1.0, 0.0), rgba=(1, 1, 1, 1), emission=1.0,
                          specular=0.0, on_turntable=False)
    scene = SceneConfig(objects=[marker], lights=[], surround=False, platter_z_mm=None,
                        ambient=0.0, slab=SlabPlacement(uv_x_mm=(-200.0, 200.0),
                                                        uv_y_mm=(-200.0, 200.0)))
    rig = SimRig(scene, max_frame_px=256)
    slab = slab_for_rig(rig, (5, 5), (64, 64))

    def moments(img: np.ndarray) -> tuple[float, float]:
        g = img.astype(np.float64).mean(-1)
        xs = np.arange(g.shape[1])
        w = g.sum(axis=0)
        cx = float((w * xs).sum() / w.sum())
        return cx, float((w * (xs - cx) ** 2).sum() / w.sum())

    c0, v0 = moments(render_slab_image(rig, slab, 2, 2))
    c1, _ = moments(render_slab_image(rig, slab, 2, 3))
    disparity = abs(c1 - c0)
    assert disparity == pytest.approx(100 * (1 - 500 / 700) * 64 / 250, rel=0.02)
    k = 8
    _, vk = moments(render_slab_image(rig, slab, 2, 2, prefilter=k))
    # k evenly spaced positions over one disparity: variance d^2 (k^2 - 1) / (12 k^2).
    assert vk - v0 == pytest.approx(disparity**2 * (k * k - 1) / (12 * k * k), rel=0.1)
    rig.close()

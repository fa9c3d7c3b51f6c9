"""The 4D mipmap: box-filtered levels, per-pixel level choice, storage, and its CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from lightslab.cli import app
from lightslab.lightfield import (
    MANIFEST_NAME,
    AnalyticScene,
    LightField,
    LightFieldStore,
    LightSlab,
    PinholeCamera,
    Quad,
    StoreError,
    look_at,
    open_lightfield,
    save_lightfield,
)
from lightslab.viewer import (
    MipMap,
    RenderError,
    build_mipmap,
    open_mipmap,
    render_camera,
    save_mipmap,
)
from lightslab.viewer._mipmap import box_weights, pixel_levels, render_mipmapped

UNIT = [[0, 0], [1, 0], [1, 1], [0, 1]]
runner = CliRunner()


def plane_slab(nuv: int = 5, nst: int = 128) -> LightSlab:
    uv = Quad([[-1, -1, 2, 1], [1, -1, 2, 1], [1, 1, 2, 1], [-1, 1, 2, 1]], UNIT, name="uv")
    st = Quad([[-1, 1, 0, 1], [1, 1, 0, 1], [1, -1, 0, 1], [-1, -1, 0, 1]], UNIT, name="st")
    return LightSlab(uv, st, (nuv, nuv), (nst, nst), name="plane")


@pytest.fixture(scope="module")
def scene() -> AnalyticScene:
    # fine texture on the st plane: minified views alias without a prefilter
    return AnalyticScene().add_plane([0, 0, 0], [1, 0, 0], [0, 1, 0], half_sizes=(1, 1), freq=15.0)


@pytest.fixture(scope="module")
def lf(scene: AnalyticScene) -> LightField:
    slab = plane_slab()
    return LightField([slab], [scene.sample_slab(slab)])


def far_camera(dist: float, width: int = 48, scale: int = 1) -> PinholeCamera:
    f = 48.0 * scale
    w = width * scale
    return PinholeCamera(f, f, (w - 1) / 2, (w - 1) / 2, w, w,
                         look_at([0.05, 0.03, dist], [0, 0, 0], up=[0, 1, 0]))


def supersampled_truth(scene: AnalyticScene, dist: float, width: int = 48) -> np.ndarray:
    # 8x: at 4x the fine texture still aliases in the "truth" itself at some distances
    hi = scene.render(far_camera(dist, width, 8)).astype(np.float32)
    return hi.reshape(width, 8, width, 8, 3).mean(axis=(1, 3))


def rmse(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean((a.astype(np.float32) - b) ** 2)))


def test_box_weights_rows_sum_to_one_and_factor_two_is_box_or_tent() -> None:
    for n, m, c in ((8, 4, "cell"), (7, 4, "cell"), (17, 9, "corner"), (16, 9, "corner")):
        idx, w = box_weights(n, m, c)
        dense = np.zeros((m, n))
        np.add.at(dense, (np.arange(m)[:, None], idx), w)
        np.testing.assert_allclose(dense.sum(axis=1), 1.0, rtol=1e-6)
    idx, w = box_weights(8, 4, "cell")
    np.testing.assert_allclose(np.sort(w, axis=1), 0.5)
    idx, w = box_weights(17, 9, "corner")
    np.testing.assert_allclose(sorted(w[4]), [0.25, 0.25, 0.5])


def test_levels_shapes_and_constant_field_stays_constant() -> None:
    slab = plane_slab(5, 64)
    samples = np.full((*slab.shape, 3), 77, np.uint8)
    mm = build_mipmap(LightField([slab], [samples]))
    assert (mm.n_uv_levels, mm.n_st_levels) == (3, 7)  # uv 5 -> 3 -> 2, st 64 -> ... -> 1
    assert mm.level_slabs[(1, 2)][0].uv_samples == (3, 3)
    assert mm.level_slabs[(1, 2)][0].st_samples == (16, 16)
    for key in mm.level_keys:
        lv = mm.level(*key)
        assert lv.sample_array(0).shape == (*mm.level_slabs[key][0].shape, 3)
        assert (lv.sample_array(0) == 77).all()


def test_box_level_is_the_mean_of_2x2(lf: LightField) -> None:
    mm = build_mipmap(lf, max_uv_levels=1, max_st_levels=2)
    a = lf.sample_array(0).astype(np.float32)
    want = a.reshape(5, 5, 64, 2, 64, 2, 3).mean(axis=(3, 5))
    got = mm.level(0, 1).sample_array(0).astype(np.float32)
    assert np.abs(got - want).max() <= 0.5 + 1e-4


def test_minified_views_alias_less_with_the_mipmap(lf: LightField, scene: AnalyticScene) -> None:
    mm = build_mipmap(lf)
    for dist in (4.0, 12.0):  # 2.6x and 8x minified
        truth = supersampled_truth(scene, dist)
        plain = rmse(render_camera(lf, far_camera(dist), "uvst"), truth)
        pre = rmse(render_camera(lf, far_camera(dist), "uvst", mipmap=mm), truth)
        assert pre < 0.4 * plain, (dist, plain, pre)


def test_level_grows_with_distance_and_magnified_view_is_unchanged(lf: LightField) -> None:
    mm = build_mipmap(lf)
    near = render_mipmapped(lf, far_camera(6.0), "uvst", mm, 0.0, 1, None)
    far = render_mipmapped(lf, far_camera(24.0), "uvst", mm, 0.0, 1, None)
    l_near = pixel_levels(mm, far_camera(6.0), near.coverage)[1][near.coverage == 0]
    l_far = pixel_levels(mm, far_camera(24.0), far.coverage)[1][far.coverage == 0]
    assert np.median(l_far) == pytest.approx(np.median(l_near) + 2.0, abs=0.3)  # 4x farther
    assert np.median(l_near) > 0.5
    # st footprint 2.4 / 300 * 64 = 0.5 samples per pixel: magnified, level 0 only
    close = PinholeCamera(300, 300, 23.5, 23.5, 48, 48, look_at([0.0, 0.0, 2.4], [0, 0, 0], up=[0, 1, 0]))
    np.testing.assert_array_equal(render_camera(lf, close, "uvst", mipmap=mm),
                                  render_camera(lf, close, "uvst"))


def test_mipmap_refuses_depth_mode_and_other_slabs(lf: LightField) -> None:
    mm = build_mipmap(lf, max_st_levels=2)
    with pytest.raises(RenderError, match="does not support mode depth"):
        render_camera(lf, far_camera(6.0), "depth", mipmap=mm)
    other = LightField([plane_slab(3, 32)], [np.zeros((3, 3, 32, 32, 3), np.uint8)])
    with pytest.raises(RenderError, match="another light field"):
        render_camera(other, far_camera(6.0), "uvst", mipmap=mm)


def test_store_round_trip_lazy_and_stale(lf: LightField, tmp_path: Path) -> None:
    path = tmp_path / "lf"
    save_lightfield(lf, path, progress=False)
    assert open_mipmap(path) is None  # none stored yet
    mm = build_mipmap(lf, max_st_levels=4)
    save_mipmap(mm, path)
    manifest = json.loads((path / MANIFEST_NAME).read_text())
    assert len(manifest["mipmap"]["levels"]) == mm.n_uv_levels * 4 - 1
    back = open_mipmap(path)
    assert isinstance(back, MipMap) and back.loader is not None and not back._levels
    np.testing.assert_array_equal(back.level(1, 2).sample_array(0), mm.level(1, 2).sample_array(0))
    assert list(back._levels) == [(1, 2)]  # only what was asked for was read
    # mipmap=True on a light field opened from the store uses the stored levels
    opened = open_lightfield(path)
    cam = far_camera(12.0)
    np.testing.assert_array_equal(render_camera(opened, cam, "uvst", mipmap=True),
                                  render_camera(lf, cam, "uvst", mipmap=mm))
    assert opened.__dict__["_mipmap"].loader is not None
    # corrupt level: named
    target = next(p for p in (path / "mipmap" / "uv1_st2_slab0").rglob("*")
                  if p.is_file() and "c" in p.parts[-7:])
    data = bytearray(target.read_bytes())
    data[-1] ^= 0xFF
    target.write_bytes(bytes(data))
    with pytest.raises(StoreError, match="uv1_st2_slab0"):
        open_mipmap(path).level(1, 2)  # type: ignore[union-attr]
    # rewriting an image makes the mipmap stale: ignored
    LightFieldStore.open(path).write_image(0, 0, 0, np.zeros((128, 128, 3), np.uint8))
    assert open_mipmap(path) is None


def test_cli_mipmap_and_render_with_it(lf: LightField, tmp_path: Path) -> None:
    path = tmp_path / "lf"
    save_lightfield(lf, path, progress=False)
    res = runner.invoke(app, ["mipmap", str(path)])
    assert res.exit_code == 0, res.output
    assert "levels" in res.output and open_mipmap(path) is not None
    far_camera(12.0).save(tmp_path / "cam.json")
    out = tmp_path / "v.png"
    res = runner.invoke(app, ["render", str(path), "--camera", str(tmp_path / "cam.json"),
                              "--mipmap", "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert out.is_file()
    res = runner.invoke(app, ["render", str(path), "--uv", "1", "1", "--mipmap", "--out", str(out)])
    assert res.exit_code != 0 and "--mipmap applies to --camera" in res.output

"""The depth channel: in LightField, in the zarr store, in .lfz, and `lightslab depth`."""

from __future__ import annotations

import functools
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from lightslab.compression import (
    CompressionSettings,
    LfzError,
    compress_lightfield,
    decompress,
    load_lfz,
    read_lfz,
)
from lightslab.compression._depthcodec import (
    decode_view,
    depth_range,
    encode_view,
    max_disparity_error,
)
from lightslab.lightfield import (
    MANIFEST_NAME,
    GeometryError,
    LightField,
    LightFieldStore,
    LightSlab,
    Quad,
    SlabDepth,
    StoreError,
    open_lightfield,
    save_lightfield,
)

UNIT = [[0, 0], [1, 0], [1, 1], [0, 1]]
FAST = CompressionSettings(codebook=32, codebook2=8, niter=2)


def small_slab(nu: int = 4, nv: int = 3, ns: int = 12, nt: int = 8, name: str = "s") -> LightSlab:
    uv = Quad([[-1, -1, 0, 1], [1, -1, 0, 1], [1, 1, 0, 1], [-1, 1, 0, 1]], UNIT, name="uv")
    st = Quad([[-1, 1, 2, 1], [1, 1, 2, 1], [1, -1, 2, 1], [-1, -1, 2, 1]], UNIT, name="st")
    return LightSlab(uv, st, (nu, nv), (ns, nt), name=name)


def random_depth(slab: LightSlab, seed: int) -> SlabDepth:
    rng = np.random.default_rng(seed)
    nt, ns = slab.shape[2:]
    # piecewise smooth, as real disparity: a ramp plus a step, plus noise
    ramp = np.linspace(-3.0, 5.0, ns, dtype=np.float32)[None, None, None, :]
    disp = np.broadcast_to(ramp, slab.shape).copy()
    disp[..., : nt // 2, :] += 2.0
    disp += rng.normal(0, 0.05, slab.shape).astype(np.float32)
    conf = rng.random(slab.shape, dtype=np.float32)
    return SlabDepth(disp, conf)


def lf_with_depth(seed: int = 0, second_depth: bool = False) -> LightField:
    rng = np.random.default_rng(seed)
    slabs = [small_slab(name="a"), small_slab(2, 2, 8, 4, name="b")]
    samples = [rng.integers(0, 256, (*s.shape, 3), dtype=np.uint8) for s in slabs]
    depth = [random_depth(slabs[0], seed), random_depth(slabs[1], seed + 1) if second_depth else None]
    return LightField(slabs, samples, metadata={"t": 1}, depth=depth)


def assert_depth_equal(a: SlabDepth | None, b: SlabDepth | None) -> None:
    assert a is not None and b is not None
    np.testing.assert_array_equal(a.disparity, b.disparity)
    np.testing.assert_array_equal(a.confidence, b.confidence)


# -- LightField ---------------------------------------------------------------------------
def test_lightfield_depth_default_none_and_shape_checked() -> None:
    slab = small_slab()
    samples = [np.zeros((*slab.shape, 3), np.uint8)]
    assert LightField([slab], samples).depth is None
    assert not LightField([slab], samples).has_depth
    bad = SlabDepth(np.zeros((1, 1, 2, 2), np.float32), np.zeros((1, 1, 2, 2), np.float32))
    with pytest.raises(GeometryError, match="depth has shape"):
        LightField([slab], samples, depth=[bad])
    with pytest.raises(GeometryError, match="1 slabs but 2 depth"):
        LightField([slab], samples, depth=[None, None])


# -- store --------------------------------------------------------------------------------
def test_store_round_trip_and_info(tmp_path: Path) -> None:
    lf = lf_with_depth()
    save_lightfield(lf, tmp_path / "lf", progress=False)
    back = open_lightfield(tmp_path / "lf")
    assert back.depth is not None and back.depth[1] is None
    assert_depth_equal(back.depth[0], lf.depth[0] if lf.depth else None)
    store = LightFieldStore.open(tmp_path / "lf", mode="r")
    assert store.has_depth() and store.has_depth(0) and not store.has_depth(1)
    entry = json.loads((tmp_path / "lf" / MANIFEST_NAME).read_text())["depth"]
    assert entry[1] is None and len(entry[0]["disparity_sha256"]) == 64


def test_old_store_without_depth_opens_with_none(tmp_path: Path) -> None:
    lf = lf_with_depth()
    save_lightfield(LightField(lf.slabs, lf.samples), tmp_path / "lf", progress=False)
    manifest = json.loads((tmp_path / "lf" / MANIFEST_NAME).read_text())
    assert "depth" not in manifest  # an untouched store has the old layout exactly
    back = open_lightfield(tmp_path / "lf")
    assert back.depth is None
    assert LightFieldStore.open(tmp_path / "lf", mode="r").read_all_depth() is None


def test_write_depth_in_place_replaces_and_rejects_bad_shape(tmp_path: Path) -> None:
    lf = lf_with_depth()
    save_lightfield(LightField(lf.slabs, lf.samples), tmp_path / "lf", progress=False)
    store = LightFieldStore.open(tmp_path / "lf")
    d1 = random_depth(lf.slabs[1], 5)
    store.write_depth(1, d1)
    store.write_depth(1, random_depth(lf.slabs[1], 6))  # replaced, not appended
    store.write_depth(1, d1)
    assert_depth_equal(LightFieldStore.open(tmp_path / "lf", mode="r").read_depth(1), d1)
    assert not list((tmp_path / "lf").glob(".depth*"))  # no temporary folder left
    with pytest.raises(StoreError, match=r"depth of slab 0 has shape .* expected \(3, 4, 8, 12\)"):
        store.write_depth(0, d1)
    with pytest.raises(StoreError, match="read-only"):
        LightFieldStore.open(tmp_path / "lf", mode="r").write_depth(1, d1)


def test_corrupt_depth_is_named(tmp_path: Path) -> None:
    lf = lf_with_depth()
    save_lightfield(lf, tmp_path / "lf", progress=False)
    chunk = next(p for p in (tmp_path / "lf" / "depth0" / "disparity").rglob("*") if p.is_file()
                 and p.parent.name != "disparity")
    data = bytearray(chunk.read_bytes())
    data[-1] ^= 0xFF
    chunk.write_bytes(bytes(data))
    with pytest.raises(StoreError, match=r"disparity of slab 0's depth .*lightslab depth"):
        open_lightfield(tmp_path / "lf")


def test_rewriting_an_image_drops_that_slabs_depth(tmp_path: Path) -> None:
    lf = lf_with_depth(second_depth=True)
    save_lightfield(lf, tmp_path / "lf", progress=False)
    store = LightFieldStore.open(tmp_path / "lf")
    store.write_image(0, 0, 0, np.zeros((8, 12, 3), np.uint8))
    back = open_lightfield(tmp_path / "lf")
    assert back.depth is not None and back.depth[0] is None and back.depth[1] is not None


def test_interrupted_depth_write_leaves_old_depth(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    lf = lf_with_depth()
    save_lightfield(lf, tmp_path / "lf", progress=False)
    store = LightFieldStore.open(tmp_path / "lf")

    def boom(*args: object, **kw: object) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(LightFieldStore, "flush", boom)  # dies before the manifest changes
    with pytest.raises(KeyboardInterrupt):
        store.write_depth(0, random_depth(lf.slabs[0], 9))
    monkeypatch.undo()
    back = open_lightfield(tmp_path / "lf")
    assert back.depth is not None
    assert_depth_equal(back.depth[0], lf.depth[0] if lf.depth else None)


# -- .lfz ---------------------------------------------------------------------------------
def test_codec_view_round_trip_within_half_step() -> None:
    rng = np.random.default_rng(1)
    d = rng.normal(0, 4, (9, 13)).astype(np.float32)
    d[0, 0] = np.nan
    c = rng.random((9, 13), dtype=np.float32)
    lo, hi = depth_range(d)
    d2, c2 = decode_view(encode_view(d, c, lo, hi), (9, 13), lo, hi)
    ok = np.isfinite(d)
    assert np.abs(d2[ok] - d[ok]).max() <= max_disparity_error(lo, hi) * 1.001 + 1e-6
    assert np.abs(c2[ok] - c[ok]).max() <= 1 / 510 + 1e-6
    assert d2[0, 0] == pytest.approx(lo) and c2[0, 0] == 0.0
    # a constant map (hi == lo) is exact
    z = np.full((3, 4), 2.5, np.float32)
    z2, _ = decode_view(encode_view(z, z * 0, 2.5, 2.5), (3, 4), 2.5, 2.5)
    np.testing.assert_array_equal(z2, z)


def test_lfz_carries_depth_and_decompress_restores_it(tmp_path: Path) -> None:
    lf = lf_with_depth(second_depth=True)
    path = tmp_path / "x.lfz"
    compress_lightfield(lf, path, FAST)
    _, header = read_lfz(path)
    assert header.version == 4 and header.depth is not None
    depth = getattr(load_lfz(path), "depth", None)
    assert depth is not None and lf.depth is not None
    for k, (a, b) in enumerate(zip(depth, lf.depth, strict=True)):
        assert a is not None and b is not None
        lo, hi = header.depth.ranges[k] or (0.0, 0.0)
        assert np.abs(a.disparity - b.disparity).max() <= max_disparity_error(lo, hi) * 1.001 + 1e-6
        assert np.abs(a.confidence - b.confidence).max() <= 1 / 510 + 1e-6
    # the .lfz source renders mode depth with its own depth
    from lightslab.viewer import render_uv_view

    source = load_lfz(path)
    img = render_uv_view(source, 1.5, 1.5, 0, "depth")
    ref = render_uv_view(source, 1.5, 1.5, 0, "depth", depth=[lf.depth[0], lf.depth[1]])
    assert np.abs(img.astype(int) - ref).max() <= 2  # quantised depth: at most a level or two
    back = decompress(path)
    assert back.depth is not None and back.depth[0] is not None
    save_lightfield(back, tmp_path / "store", progress=False)
    again = open_lightfield(tmp_path / "store")
    assert_depth_equal(again.depth[0] if again.depth else None, back.depth[0])


def test_lfz_without_depth_is_unchanged_version_3(tmp_path: Path) -> None:
    lf = lf_with_depth()
    plain = LightField(lf.slabs, lf.samples, metadata=lf.metadata)
    compress_lightfield(plain, tmp_path / "a.lfz", FAST)
    src, header = read_lfz(tmp_path / "a.lfz")
    assert header.version == 3 and header.depth is None
    assert getattr(src, "depth", "missing") is None
    assert b'"depth"' not in (tmp_path / "a.lfz").read_bytes()[:4096]


def test_lfz_depth_bit_flip_is_named(tmp_path: Path) -> None:
    lf = lf_with_depth()
    path = tmp_path / "x.lfz"
    compress_lightfield(lf, path, FAST)
    data = bytearray(path.read_bytes())
    data[-40] ^= 0x55  # inside the last section: the last view's depth
    path.write_bytes(bytes(data))
    with pytest.raises(LfzError, match=r"section depth 0/2/3"):
        read_lfz(path)


def test_depth_compresses(tmp_path: Path) -> None:
    slab = small_slab(4, 3, 48, 32)
    rng = np.random.default_rng(0)
    samples = [rng.integers(0, 256, (*slab.shape, 3), dtype=np.uint8)]
    ramp = np.linspace(-3.0, 5.0, 48, dtype=np.float32)
    disp = np.broadcast_to(ramp, slab.shape).copy()
    disp[..., :16, :] += 2.0  # a step: an occlusion edge
    conf = np.where(np.abs(np.diff(disp, axis=2, append=0)) > 1, 0.0, 1.0).astype(np.float32)
    compress_lightfield(LightField([slab], samples), tmp_path / "a.lfz", FAST)
    compress_lightfield(LightField([slab], samples, depth=[SlabDepth(disp, conf)]),
                        tmp_path / "b.lfz", FAST)
    extra = (tmp_path / "b.lfz").stat().st_size - (tmp_path / "a.lfz").stat().st_size
    raw = disp.nbytes + conf.nbytes
    assert 0 < extra < raw / 8  # piecewise-smooth depth: float32 pair at least 8x smaller


def test_copy_of_store_keeps_depth(tmp_path: Path) -> None:
    lf = lf_with_depth()
    save_lightfield(lf, tmp_path / "lf", progress=False)
    shutil.copytree(tmp_path / "lf", tmp_path / "copy")
    assert open_lightfield(tmp_path / "copy").has_depth


# -- CLI: lightslab depth, render --mode depth -------------------------------------------------
@pytest.fixture(scope="module")
def scene_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from lightslab.lightfield import AnalyticScene

    uv = Quad([[-1, -1, 3, 1], [1, -1, 3, 1], [1, 1, 3, 1], [-1, 1, 3, 1]], UNIT, name="uv")
    st = Quad([[-1, 1, 0, 1], [1, 1, 0, 1], [1, -1, 0, 1], [-1, -1, 0, 1]], UNIT, name="st")
    slabs = [LightSlab(uv, st, (4, 4), (32, 32), name="a"), LightSlab(uv, st, (3, 3), (24, 24), name="b")]
    scene = AnalyticScene().add_sphere([0, 0, -0.3], 0.6, freq=3.0).add_plane(
        [0, 0, -1], [1, 0, 0], [0, 1, 0], freq=2.0)
    path = tmp_path_factory.mktemp("lf") / "scene.lf"
    save_lightfield(LightField(slabs, [scene.sample_slab(s) for s in slabs]), path, progress=False)
    return path


def _cli(args: list[str]) -> tuple[int, str]:
    from typer.testing import CliRunner

    from lightslab.cli import app

    res = CliRunner().invoke(app, args)
    return res.exit_code, res.output


def test_cli_depth_in_place_then_render_depth(scene_store: Path, tmp_path: Path) -> None:
    store = tmp_path / "lf"
    shutil.copytree(scene_store, store)
    out_png = tmp_path / "d.png"
    code, text = _cli(["render", str(store), "--uv", "1.5", "1.5", "--mode", "depth", "--out", str(out_png)])
    assert code != 0 and "no depth channel" in text and "lightslab depth" in text
    assert len(text.strip().splitlines()) == 1
    code, text = _cli(["depth", str(store), "--knob", "n_steps=9", "--knob", "radius=2"])
    assert code == 0, text
    back = open_lightfield(store)
    assert back.depth is not None and all(d is not None for d in back.depth)
    code, text = _cli(["render", str(store), "--uv", "1.5", "1.5", "--mode", "depth", "--out", str(out_png)])
    assert code == 0, text
    assert out_png.is_file()


def test_cli_depth_out_copy_and_slab_choice(scene_store: Path, tmp_path: Path) -> None:
    out = tmp_path / "withdepth.lf"
    code, text = _cli(["depth", str(scene_store), "--out", str(out), "--slab", "1", "--knob", "n_steps=9"])
    assert code == 0, text
    assert open_lightfield(scene_store).depth is None  # the input is untouched
    d = open_lightfield(out).depth
    assert d is not None and d[0] is None and d[1] is not None
    assert not list(tmp_path.glob(".withdepth*"))
    code, text = _cli(["depth", str(scene_store), "--out", str(out)])
    assert code != 0 and "overwrite" in text


def test_cli_depth_bad_knob_and_slab(scene_store: Path) -> None:
    code, text = _cli(["depth", str(scene_store), "--knob", "n_stepz=9"])
    assert code != 0 and "unknown" in text and "n_steps" in text
    code, text = _cli(["depth", str(scene_store), "--slab", "5"])
    assert code != 0 and "slabs 0..1" in text


def test_cli_depth_interrupted_writes_nothing(scene_store: Path, tmp_path: Path,
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    import lightslab.viewer as viewer

    store = tmp_path / "lf"
    shutil.copytree(scene_store, store)
    calls = []
    real = viewer.estimate_depth

    @functools.wraps(real)  # keeps the knobs' signature
    def second_fails(lf: object, slab: int = 0, **kw: object) -> SlabDepth:
        calls.append(slab)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(lf, slab, **kw)  # type: ignore[arg-type]

    monkeypatch.setattr(viewer, "estimate_depth", second_fails)
    code, _ = _cli(["depth", str(store), "--knob", "n_steps=9"])
    assert code != 0 and calls == [0, 1]
    assert open_lightfield(store).depth is None  # slab 0's estimate was not written alone
    calls.clear()
    code, _ = _cli(["depth", str(store), "--out", str(tmp_path / "o.lf"), "--knob", "n_steps=9"])
    assert code != 0 and not (tmp_path / "o.lf").exists()
    assert not list(tmp_path.glob(".o*"))


# -- simulated truth: MuJoCo's depth buffer -----------------------------------------------------
def test_sim_true_depth_matches_ray_casts_and_the_card_plane() -> None:
    import os

    os.environ.setdefault("MUJOCO_GL", "egl")
    import mujoco

    from lightslab.simulation import (
        SimRig,
        SlabPlacement,
        sheared_camera,
        slab_for_rig,
        true_slab_depth,
        true_slab_points,
    )
    from lightslab.viewer import disparity_of_points

    scene = Path(__file__).resolve().parents[1] / "configs" / "scenes" / "default.yaml"
    rig = SimRig(scene)
    slab = slab_for_rig(rig, (2, 2), (25, 25), SlabPlacement(uv_x_mm=(-100, 100), uv_y_mm=(-100, 100)))
    X = true_slab_points(rig, slab)
    assert X.shape == (2, 2, 25, 25, 3)
    cam = sheared_camera(slab, slab.index_to_uv(np.array([1.0, 0.0])))
    C = cam.T_world_cam[:3, 3]
    for x, y in ((12, 12), (3, 20), (20, 5), (0, 0)):
        ray = cam.T_world_cam[:3, :3] @ np.array([(x - cam.cx) / cam.fx, (y - cam.cy) / cam.fy, 1.0])
        u = ray / np.linalg.norm(ray)
        geom = np.array([-1], np.int32)
        dist_m = mujoco.mj_ray(rig.model, rig.data, C / 1000, u, None, 1, -1, geom)
        np.testing.assert_allclose(X[0, 1, y, x], C + u * dist_m * 1000, atol=0.5)
    # the card stands at y = 120 mm behind the objects: every sample that sees it, at 120
    card = np.abs(X[..., 1] - 120.0) < 0.5
    assert card.mean() > 0.1
    depth = true_slab_depth(rig, slab, points=X)
    want = disparity_of_points(slab, X[card])
    np.testing.assert_allclose(depth.disparity[card], want, rtol=1e-5, atol=1e-4)
    assert want.min() > 0  # beyond the st plane: positive disparity
    assert np.all(depth.confidence == 1.0)  # the surround closes the scene: every ray hits


def test_cli_depth_replaces_a_corrupt_depth(scene_store: Path, tmp_path: Path) -> None:
    store = tmp_path / "lf"
    shutil.copytree(scene_store, store)
    LightFieldStore.open(store).write_depth(
        1, SlabDepth(np.zeros((3, 3, 24, 24), np.float32), np.zeros((3, 3, 24, 24), np.float32)))
    chunk = next(p for p in (store / "depth1" / "confidence").rglob("*")
                 if p.is_file() and p.parent.name != "confidence")
    chunk.write_bytes(b"garbage")
    with pytest.raises(StoreError, match="depth"):
        open_lightfield(store)
    code, text = _cli(["depth", str(store), "--slab", "1", "--knob", "n_steps=9"])
    assert code == 0, text
    back = open_lightfield(store)
    assert back.depth is not None and back.depth[1] is not None

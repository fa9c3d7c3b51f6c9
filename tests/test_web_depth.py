"""The browser viewer's mode ``depth`` (headless Chromium, WebGL2 on SwiftShader).

The analytic two-plane scene (``tests/_planes.py``) with its estimated depth, served as a
store, as a ``.lfz`` and as two slabs: the depth endpoint sends exactly the stored depth,
the page's depth view matches the CPU renderer's ``depth`` mode (>= ``MIN_DB``) and, between
uv samples, beats the page's own uvst view against the scene's exact rays; a light field
without depth answers the endpoint with a JSON 404 and the page never offers the mode.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import numpy as np
import pytest
from _browser import (
    Browser,
    ViewerServer,
    cam_fragment,
    canvas,
    open_browser,
    psnr,
    quiet,
    uv_hash,
)
from _planes import ST_Z, planes_scene, slab_pair

from lightslab.compression import CompressionSettings, compress_lightfield, load_lfz, read_lfz
from lightslab.lightfield import (
    AnalyticScene,
    LightField,
    LightFieldStore,
    LightSlab,
    PinholeCamera,
    Quad,
    SlabDepth,
    look_at,
    save_lightfield,
)
from lightslab.viewer import (
    SourceData,
    estimate_depth,
    render_camera_full,
    render_uv_view,
)

# browser against CPU, mode depth: float32 in the shader against float64 on the CPU moves a
# few nearest-sample depth reads across a pixel boundary; measured 68-89 dB (a few pixels
# one level apart) on SwiftShader
MIN_DB = 50.0
N_UV, N_ST = 5, 64
# between uv samples, against the scene's exact rays: measured 30-40 dB for the page's depth
# view, 17-20 dB for its uvst view
MIN_GAIN_DB = 8.0
UV_VIEWS = ((1.5, 2.5), (2.5, 1.5), (1.25, 2.75))


def uv_view_truth(scene: AnalyticScene, slab: LightSlab, row: float, col: float) -> np.ndarray:
    """The exact rays of the view from uv grid position (col, row) through every st sample
    centre (what ``render_uv_view`` approximates)."""
    nt, ns = slab.shape[2:]
    o = slab.uv.tex_to_xyzw(slab.index_to_uv(np.array([col, row])))
    o = o[:3] / o[3]
    c, r = np.meshgrid(np.arange(ns, dtype=float), np.arange(nt, dtype=float))
    X = slab.st.tex_to_xyzw(slab.index_to_st(np.stack([c, r], axis=-1)))
    d = X[..., :3] / X[..., 3:] - o
    rgb = scene.radiance(np.broadcast_to(o, d.shape).copy(), d)
    return np.clip(rgb + 0.5, 0, 255).astype(np.uint8)


def depth_bytes(d: SlabDepth) -> bytes:
    """What docs/viewer-api.md says the endpoint sends: float32 LE (NV, NU, NT, NS, 2)."""
    return np.stack([d.disparity, d.confidence], axis=-1).astype("<f4").tobytes()


def shifted_slab(dx: float, dy: float, n_st: int) -> LightSlab:
    """As ``slab_pair`` moved by (``dx``, ``dy``) (a second slab overlapping the first), with
    ``n_st`` x ``n_st`` st samples."""
    tex = [[0, 0], [1, 0], [1, 1], [0, 1]]
    x0, x1, y0, y1 = -1 + dx, 1 + dx, -1 + dy, 1 + dy
    uv = Quad([[x0, y0, 0, 1], [x1, y0, 0, 1], [x1, y1, 0, 1], [x0, y1, 0, 1]], tex)
    st = Quad([[x0, y1, ST_Z, 1], [x1, y1, ST_Z, 1], [x1, y0, ST_Z, 1], [x0, y0, ST_Z, 1]], tex)
    return LightSlab(uv, st, (N_UV, N_UV), (n_st, n_st), name="b")


@dataclass
class Fields:
    scene: AnalyticScene
    plain: LightField  # no depth
    deep: LightField  # the same samples with the estimated depth
    two: LightField  # two slabs, both with depth
    store: Path
    lfz: Path


@pytest.fixture(scope="module")
def fields(tmp_path_factory: pytest.TempPathFactory) -> Fields:
    root = tmp_path_factory.mktemp("web-depth")
    scene = planes_scene()
    slab = slab_pair(N_UV, N_ST)
    plain = LightField([slab], [scene.sample_slab(slab)], background_rgb=(20, 30, 40))
    d = estimate_depth(plain, progress=False)
    deep = LightField(plain.slabs, plain.samples, background_rgb=(20, 30, 40), depth=[d])
    save_lightfield(deep, root / "planes")
    settings = CompressionSettings(codebook=64, codebook2=16, niter=2, tile=(1, 1, 2, 2))
    lfz = compress_lightfield(deep, root / "planes.lfz", settings).path
    # another st resolution than slab 0's; offset in y too, so that the slabs' edge margins
    # (which decide who draws where both cover a pixel) never tie over an area
    b = shifted_slab(1.0, 0.25, N_ST // 2)
    two0 = LightField([slab, b], [plain.samples[0], scene.sample_slab(b)], background_rgb=(20, 30, 40))
    two = LightField(two0.slabs, two0.samples, background_rgb=(20, 30, 40),
                     depth=[d, estimate_depth(two0, slab=1, progress=False)])
    return Fields(scene, plain, deep, two, root / "planes", Path(lfz))


@pytest.fixture(scope="module")
def browser() -> Iterator[Browser]:
    yield from open_browser()


@pytest.fixture(scope="module")
def server(fields: Fields) -> Iterator[ViewerServer]:
    s = ViewerServer().start()
    s.add_path("store", fields.store)  # what `lightslab view STORE` serves
    s.add_path("lfz", fields.lfz)  # and `lightslab view X.lfz`
    plain, two = SourceData(fields.plain, "plain.lf"), SourceData(fields.two, "two.lf")
    s.add("plain", lambda: plain)
    s.add("two", lambda: two)
    yield s
    s.stop()


def url(server: ViewerServer, name: str) -> str:
    return f"http://{server.host}:{server.port}/{name}/"


def between_camera() -> PinholeCamera:
    """A camera off the uv plane, between uv samples, seeing the slab's middle."""
    return PinholeCamera(220, 220, 47.5, 47.5, 96, 96, look_at([0.23, -0.17, -0.3], [0.1, 0, ST_Z]))


# -- the endpoint ----------------------------------------------------------------------------
def test_depth_endpoint_sends_the_stored_depth(server: ViewerServer, fields: Fields) -> None:
    store = LightFieldStore.open(fields.store, "r")
    want = store.read_depth(0)
    assert want is not None
    m = httpx.get(url(server, "store") + "api/lightfield.json").json()
    assert m["slabs"][0]["depth"] is True and m["depth_bytes"] == 8 * want.disparity.size
    assert m["depth_model"]["vis_sigma"] > 0 and m["depth_model"]["fixed_point_iters"] >= 0
    r = httpx.get(url(server, "store") + "api/depth/0.bin")
    assert r.status_code == 200 and r.headers["content-type"] == "application/octet-stream"
    got = np.frombuffer(r.content, "<f4").reshape(*want.disparity.shape, 2)
    np.testing.assert_array_equal(got[..., 0], want.disparity)
    np.testing.assert_array_equal(got[..., 1], want.confidence)
    assert r.content == depth_bytes(want)
    # the .lfz: the (quantised) depth the file carries, as read_lfz attaches it
    carried = vars(read_lfz(fields.lfz)[0])["depth"][0]
    r = httpx.get(url(server, "lfz") + "api/depth/0.bin")
    assert r.status_code == 200 and r.content == depth_bytes(carried)
    assert httpx.get(url(server, "lfz") + "api/lightfield.json").json()["slabs"][0]["depth"] is True
    # multi-slab: each slab's own
    r = httpx.get(url(server, "two") + "api/depth/1.bin")
    assert r.content == depth_bytes(fields.two.depth[1])  # type: ignore[index,arg-type]


def test_depth_endpoint_errors(server: ViewerServer) -> None:
    m = httpx.get(url(server, "plain") + "api/lightfield.json").json()
    assert m["slabs"][0]["depth"] is False and m["depth_bytes"] == 0
    r = httpx.get(url(server, "plain") + "api/depth/0.bin")
    assert r.status_code == 404 and "no depth" in r.json()["error"] and "plain.lf" in r.json()["error"]
    r = httpx.get(url(server, "store") + "api/depth/3.bin")
    assert r.status_code == 404 and "slab 3 out of range" in r.json()["error"]


# -- the page against the CPU renderer -------------------------------------------------------
def test_store_depth_view_matches_cpu_and_beats_uvst(browser: Browser, server: ViewerServer,
                                                     fields: Fields) -> None:
    lf, slab = fields.deep, fields.deep.slabs[0]
    base = url(server, "store") + "?embed=1#"
    a = quiet(browser.open(base + uv_hash(*UV_VIEWS[0], "depth"), (96, 96)))
    assert a.info["depth"] == "loaded", a.info
    for row, col in UV_VIEWS:
        quiet(browser.show(base + uv_hash(row, col, "depth"), (96, 96)))
        got = canvas(browser)
        db_cpu = psnr(got, render_uv_view(lf, row, col, mode="depth"))
        assert db_cpu >= MIN_DB, (row, col, db_cpu)
        truth = uv_view_truth(fields.scene, slab, row, col)
        quiet(browser.show(base + uv_hash(row, col, "uvst"), (96, 96)))
        gain = psnr(got, truth) - psnr(canvas(browser), truth)
        assert gain >= MIN_GAIN_DB, (row, col, gain)
    # a focal plane off st: the fall-back to uvst is refocused as the CPU's
    quiet(browser.show(base + uv_hash(1.5, 2.5, "depth", disparity=1.5), (96, 96)))
    want = render_uv_view(lf, 1.5, 2.5, mode="depth", disparity=1.5)
    assert psnr(canvas(browser), want) >= MIN_DB
    # a camera between uv samples, off the uv plane
    cam = between_camera()
    frag = f"{cam_fragment(cam)}&mode=depth&disparity=0&aperture=1"
    quiet(browser.show(url(server, "store") + "?embed=1#" + frag, (96, 96)))
    got = canvas(browser)
    res = render_camera_full(lf, cam, "depth")
    want, seen = res.image, res.coverage >= 0
    assert seen.mean() > 0.9 and psnr(got, want) >= MIN_DB, psnr(got, want)
    uvst = frag.replace("mode=depth", "mode=uvst")
    quiet(browser.show(url(server, "store") + "?embed=1#" + uvst, (96, 96)))
    truth = fields.scene.render(cam)[seen]  # where the camera sees the slab
    assert psnr(got[seen], truth) >= psnr(canvas(browser)[seen], truth) + MIN_GAIN_DB


def test_lfz_and_two_slab_depth_views_match_cpu(browser: Browser, server: ViewerServer,
                                                fields: Fields) -> None:
    src = load_lfz(fields.lfz)
    a = quiet(browser.open(url(server, "lfz") + "?embed=1#" + uv_hash(2.5, 1.5, "uvst"), (96, 96)))
    assert a.info["depth"] == "available"
    # then mode depth by the URL fragment alone: the page fetches the depth and draws it
    quiet(browser.show(url(server, "lfz") + "?embed=1#" + uv_hash(2.5, 1.5, "depth"), (96, 96)))
    assert browser.eval("window.lightslab.info.depth") == "loaded"
    db = psnr(canvas(browser), render_uv_view(src, 2.5, 1.5, mode="depth"))
    assert db >= MIN_DB, db
    # two slabs: slab 1's own grid view, and a camera over both (and their overlap)
    quiet(browser.open(url(server, "two") + "?embed=1#" + uv_hash(1.5, 2.5, "depth", slab=1), (96, 96)))
    db = psnr(canvas(browser), render_uv_view(fields.two, 1.5, 2.5, slab=1, mode="depth"))
    assert db >= MIN_DB, db
    cam = PinholeCamera(140, 140, 55.5, 39.5, 112, 80, look_at([0.5, -0.1, -0.6], [0.5, 0, ST_Z]))
    frag = f"{cam_fragment(cam)}&mode=depth&disparity=0&aperture=1"
    quiet(browser.show(url(server, "two") + "?embed=1#" + frag, (112, 80)))
    res = render_camera_full(fields.two, cam, "depth")
    assert all((res.coverage == k).mean() > 0.2 for k in (-1, 0, 1))  # background, both slabs
    db = psnr(canvas(browser), res.image)
    assert db >= MIN_DB, db


# -- the mode picker -------------------------------------------------------------------------
OPTIONS_JS = "[...document.querySelectorAll('#mode option')].map((o) => o.value)"


def test_mode_offered_only_with_depth(browser: Browser, server: ViewerServer, fields: Fields) -> None:
    quiet(browser.open(url(server, "plain") + "#" + uv_hash(1.5, 2.5, "uvst"), (640, 480)))
    assert browser.eval(OPTIONS_JS) == ["nearest", "uv", "uvst"]
    assert browser.eval("window.lightslab.info.depth") == "none"
    # asked for in the URL anyway: one clear message, not another mode's image
    a = browser.open(url(server, "plain") + "#" + uv_hash(1.5, 2.5, "depth"), (640, 480))
    assert a.viewer_error and "no depth channel" in a.viewer_error, a.viewer_error
    assert not a.page_errors, a.page_errors

    # with depth: offered, fetched when first picked, then drawn as the CPU draws it
    row, col = 1.5, 2.5
    quiet(browser.open(url(server, "store") + "#" + uv_hash(row, col, "uvst"), (640, 480)))
    assert browser.eval(OPTIONS_JS) == ["nearest", "uv", "uvst", "depth"]
    assert browser.eval("window.lightslab.info.depth") == "available"  # not downloaded yet
    before = browser.eval("location.hash")
    browser.do("select", selector="#mode", value="depth")
    browser.do("wait", js="window.lightslab.info.depth === 'loaded'", timeout_ms=20000)
    browser.do("wait", js=f"location.hash !== {json.dumps(before)}", timeout_ms=5000)
    assert "mode=depth" in browser.eval("location.hash")
    assert browser.eval("document.getElementById('aperture').disabled") is True
    browser.eval("window.lightslab.frame()")
    want = render_uv_view(fields.deep, row, col, mode="depth")
    assert psnr(canvas(browser)[: want.shape[0], : want.shape[1]], want) >= MIN_DB
    assert not browser.send("eval", js="0").problems()

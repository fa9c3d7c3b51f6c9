"""The browser viewer in a real browser (headless Chromium, WebGL2 on SwiftShader).

Every case loads the page from the in-process viewer server and reads the canvas back
(``window.lightslab.pixels()``): the image must match the CPU renderer's for the same view
at >= 38 dB, for raw samples and for every ``.lfz`` layout (the page dequantises in its
shader; the CPU reads the same file through ``load_lfz``). Light fields are small so that
every file compresses in seconds; under xdist the workers build them once, in a shared
folder, and each worker keeps one browser and one server.
"""

from __future__ import annotations

import fcntl
import json
import os
import re
import struct
import time
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import parse_qsl

import httpx
import numpy as np
import pytest
from _browser import (
    Answer,
    Browser,
    ViewerServer,
    cam_fragment,
    canvas,
    open_browser,
    psnr,
    quiet,
    uv_hash,
)

from lightslab.compression import CompressionSettings, compress_lightfield, load_lfz, read_lfz
from lightslab.lightfield import (
    LightField,
    LightFieldStore,
    LightSlab,
    PinholeCamera,
    Quad,
    look_at,
)
from lightslab.viewer import SourceData, StoreData, render_camera, render_uv_view

MIN_DB = 38.0
NV = NU = 8
NT = NS = 48
LAYOUTS = ("paper", "ordered", "ycc", "residual", "predictive", "warp")
TEX = [[0, 0], [1, 0], [1, 1], [0, 1]]


# -- light fields ----------------------------------------------------------------------------
def slab_at(dx: float, dy: float, name: str) -> LightSlab:
    """uv plane at z = 1, st plane at z = 0, both 2 x 2 and shifted by (``dx``, ``dy``)."""
    def quad(z: float) -> Quad:
        return Quad([[x + dx, y + dy, z, 1] for x, y in ((-1, -1), (1, -1), (1, 1), (-1, 1))], TEX)

    return LightSlab(quad(1.0), quad(0.0), (NU, NV), (NS, NT), name=name)


def slab_samples(k: int, seed: int) -> np.ndarray:
    """Colour ramps that move one st pixel per uv step (a plane off the st plane, so
    disparity matters), plus noise (so every resampling error shows)."""
    rng = np.random.default_rng(seed)
    r, c = np.mgrid[0:NT, 0:NS].astype(np.float64)
    a = np.empty((NV, NU, NT, NS, 3), np.uint8)
    for iv in range(NV):
        for iu in range(NU):
            x, y = c + iu, r + iv
            img = np.stack([128 + 100 * np.sin(x / 3.0 + k), 128 + 100 * np.cos(y / 4.0 + k),
                            128 + 60 * np.sin((x + y) / 5.0)], -1)
            a[iv, iu] = np.clip(img + rng.normal(0, 6, img.shape), 0, 255).astype(np.uint8)
    return a


def one_slab() -> LightField:
    return LightField([slab_at(0.0, 0.0, "a")], [slab_samples(0, 1)], background_rgb=(10, 20, 30))


def two_slabs() -> LightField:
    """Two slabs side by side, overlapping by half: the page picks the slab with the larger
    edge margin where both cover a pixel, as the CPU kernel does (offset in y too, so that
    the margins never tie over an area: a tie would be decided by rounding)."""
    return LightField([slab_at(0.0, 0.0, "a"), slab_at(1.0, 0.25, "b")],
                      [slab_samples(0, 1), slab_samples(1, 2)], background_rgb=(10, 20, 30))


def settings(mode: str) -> CompressionSettings:
    return CompressionSettings(mode=mode, codebook=64, codebook2=16, niter=4, ref_spacing=4,
                               max_disparity=2.0)


def too_new_copy(src: Path, dst: Path) -> None:
    """``src`` with its format version raised past what any reader knows, the file kept
    otherwise consistent (header checksum and trailer length rewritten)."""
    data = src.read_bytes()
    pre = struct.Struct("<4sHHII")
    magic, _, flags, hlen, _ = pre.unpack_from(data, 0)
    header = json.loads(data[pre.size:pre.size + hlen])
    header["version"] = 99
    hbytes = json.dumps(header).encode()
    body = data[pre.size + hlen:-12]  # the sections, without the trailer b"LFZE" + u64
    out = pre.pack(magic, 99, flags, len(hbytes), zlib.crc32(hbytes)) + hbytes + body
    dst.write_bytes(out + struct.pack("<4sQ", b"LFZE", len(out) + 12))


@dataclass
class Fields:
    """The light fields of the session: in memory, and their ``.lfz`` files."""

    root: Path
    one: LightField
    two: LightField

    def lfz(self, mode: str, n: int = 1) -> Path:
        return self.root / f"{n}slab-{mode}.lfz"


def _shared_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    base = tmp_path_factory.getbasetemp()
    # xdist workers each get a base folder under one shared parent
    return (base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base) / "web-viewer-fields"


@pytest.fixture(scope="session")
def fields(tmp_path_factory: pytest.TempPathFactory) -> Fields:
    root = _shared_root(tmp_path_factory)
    root.mkdir(parents=True, exist_ok=True)
    one, two = one_slab(), two_slabs()
    with (root / "lock").open("w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # the first worker compresses, the other waits
        if not (root / "done").exists():
            for mode in LAYOUTS:
                compress_lightfield(one, root / f"1slab-{mode}.lfz", settings(mode))
            compress_lightfield(two, root / "2slab-predictive.lfz", settings("predictive"))
            too_new_copy(root / "1slab-paper.lfz", root / "too-new.lfz")
            (root / "done").touch()
    return Fields(root, one, two)


# -- browser and server ----------------------------------------------------------------------
@pytest.fixture(scope="session")
def browser() -> Iterator[Browser]:
    yield from open_browser()


@pytest.fixture(scope="session")
def server() -> Iterator[ViewerServer]:
    s = ViewerServer().start()
    yield s
    s.stop()


_served: dict[str, tuple[str, Any]] = {}


def served(server: ViewerServer, fields: Fields, key: str) -> tuple[str, Any]:
    """(page URL, CPU source) for ``raw``, a layout name, ``two-raw`` or ``two-predictive``."""
    if key not in _served:
        if key in ("raw", "two-raw"):
            lf = fields.one if key == "raw" else fields.two
            data = SourceData(lf, f"{key}.lf")
            _served[key] = (server.add(key, lambda: data), lf)
        else:
            # what `lightslab view X.lfz` serves (stage 1 done here, the VQ form to the page);
            # the command's own loader is exercised by the error cases
            path = fields.lfz(key.removeprefix("two-"), 2 if key.startswith("two-") else 1)
            vq, header = read_lfz(path)
            data = SourceData(vq, path.name, str(header.settings["mode"]))
            _served[key] = (server.add(key, lambda: data), load_lfz(path))
    return _served[key]


# embedded pages draw at the view's own size, at the top-left corner: any larger viewport
VIEWPORT = (128, 128)


def load(browser: Browser, url: str, viewport: tuple[int, int] = VIEWPORT) -> Answer:
    """Show ``url`` (a fresh load, or only a new fragment for the page already shown)."""
    return quiet(browser.show(url, viewport))


# the views every layout is checked on: fractional uv positions, a focal plane off the st
# plane (disparity), a synthetic aperture, and cameras off the uv plane
UV_VIEWS = [
    (3.0, 4.0, "nearest", 0.0, 1),
    (2.4, 3.3, "nearest", 0.0, 1),
    (2.5, 3.25, "uv", 0.75, 1),
    (4.6, 1.3, "uvst", -0.5, 1),
    (3.5, 3.5, "uvst", 1.0, 3),
]


def off_plane_camera(size: int = 64, eye: tuple[float, float, float] = (0.25, -0.2, 1.7),
                     target: tuple[float, float, float] = (0.1, 0.05, 0.0), f: float = 42.0
                     ) -> PinholeCamera:
    c = (size - 1) / 2
    return PinholeCamera(f, f, c, c, size, size, look_at(list(eye), list(target)))


CAM_VIEWS = [("uvst", 0.0, 1), ("uv", 0.5, 2), ("nearest", 0.0, 1)]


def check_uv(browser: Browser, url: str, src: Any, view: tuple[float, float, str, float, int],
             query: str = "embed=1", slab: int = 0) -> float:
    row, col, mode, disp, ap = view
    load(browser, f"{url}?{query}#{uv_hash(row, col, mode, disp, ap, slab)}")
    got = canvas(browser)
    want = render_uv_view(src, row, col, slab=slab, mode=mode, disparity=disp, aperture=ap)
    assert got.shape == want.shape, (got.shape, want.shape)
    db = psnr(got, want)
    assert db >= MIN_DB, f"{url} uv view {view}: {db:.1f} dB"
    return db


def check_cam(browser: Browser, url: str, src: Any, cam: PinholeCamera, mode: str,
              disp: float = 0.0, ap: int = 1, query: str = "embed=1") -> float:
    frag = f"{cam_fragment(cam)}&mode={mode}&disparity={disp:g}&aperture={ap}"
    load(browser, f"{url}?{query}#{frag}")
    got = canvas(browser)
    want = render_camera(src, cam, mode=mode, disparity=disp, aperture=ap)
    assert want.std() > 10, "the camera should see the slab"
    db = psnr(got, want)
    assert db >= MIN_DB, f"{url} camera {mode} d={disp} a={ap}: {db:.1f} dB"
    return db


# -- the page against the CPU renderer -------------------------------------------------------
@pytest.mark.parametrize("layout", ("raw", *LAYOUTS))
def test_views_match_cpu_renderer(browser: Browser, server: ViewerServer, fields: Fields,
                                  layout: str) -> None:
    url, src = served(server, fields, layout)
    for view in UV_VIEWS:
        check_uv(browser, url, src, view)
    cam = off_plane_camera()
    for mode, disp, ap in CAM_VIEWS:
        check_cam(browser, url, src, cam, mode, disp, ap)


@pytest.mark.parametrize("layout", ("raw", "predictive"))
def test_two_slabs_match_cpu_renderer(browser: Browser, server: ViewerServer, fields: Fields,
                                      layout: str) -> None:
    url, src = served(server, fields, f"two-{layout}")
    check_uv(browser, url, src, (3.3, 2.6, "uvst", 0.5, 1), slab=1)
    # a camera that sees both slabs and where they overlap, and the background beside them
    cam = off_plane_camera(size=80, eye=(0.6, 0.3, 2.2), target=(0.5, 0.0, 0.0), f=55.0)
    for mode in ("nearest", "uvst"):
        check_cam(browser, url, src, cam, mode)


# -- texture splitting -----------------------------------------------------------------------
# lowered limits (``?max_texture=&max_layers=``) that split every store of these small files
SPLIT_QUERY = "embed=1&max_texture=64&max_layers=4"


def split(info: dict[str, Any]) -> tuple[int, int]:
    """(texture arrays, texture layers) the page spread its data over (window.lightslab.info)."""
    return int(info["texture_arrays"]), int(info["texture_layers"])


@pytest.mark.parametrize("layout", ("raw", "paper", "predictive"))
def test_forced_texture_split_still_matches(browser: Browser, server: ViewerServer,
                                            fields: Fields, layout: str) -> None:
    """Under the hardware's limits every store of these files is one texture of one layer;
    under the lowered ones some must spread over several layers or arrays."""
    url, src = served(server, fields, layout)
    view = (2.5, 3.25, "uvst", 0.75, 1)
    a = load(browser, f"{url}?{SPLIT_QUERY}#{uv_hash(*view[:4])}")
    assert a.info["limits"]["maxTexture"] == 64 and a.info["limits"]["maxLayers"] == 4, a.info
    stores = a.info["stores"]
    arrays, layers = split(a.info)
    assert arrays == sum(st["arrays"] for st in stores) and layers > len(stores), a.info
    for store in stores:
        assert store["width"] <= 64 and store["height"] <= 64, store
        assert store["layers"] <= 4 * store["arrays"], store
    check_uv(browser, url, src, view, query=SPLIT_QUERY)
    check_uv(browser, url, src, (4.6, 1.3, "nearest", 0.0, 1), query=SPLIT_QUERY)
    check_cam(browser, url, src, off_plane_camera(), "uv", 0.5, 2, query=SPLIT_QUERY)


# -- controls --------------------------------------------------------------------------------
CONTROLS_VIEWPORT = (480, 360)
ORBIT = "eye=0.1,0.05,1.8&look=0,0,0&up=0,-1,0&fov=55&mode=uvst&disparity=0&aperture=1"


def fragment(browser: Browser) -> dict[str, str]:
    return dict(parse_qsl(browser.eval("location.hash").lstrip("#")))


def settled(browser: Browser, before: str) -> dict[str, str]:
    """The fragment once the page has written the new view into it and stopped changing
    it (it writes at most a few times a second, so a slow machine may first write a pose
    from the middle of a drag), after one more synchronous frame."""
    browser.do("wait", js=f"location.hash !== {json.dumps(before)}", timeout_ms=5000)
    last = browser.eval("location.hash")
    for _ in range(20):  # until two looks 0.5 s apart agree (the page writes within 0.5 s)
        time.sleep(0.5)
        now = browser.eval("location.hash")
        if now == last:
            break
        last = now
    browser.eval("window.lightslab.frame()")
    return fragment(browser)


def test_orbit_drag_and_keys_move_the_camera(browser: Browser, server: ViewerServer,
                                             fields: Fields) -> None:
    url, _ = served(server, fields, "raw")
    # small: SwiftShader draws every pointer move's frame on the CPU
    quiet(browser.open(f"{url}#{ORBIT}", CONTROLS_VIEWPORT))
    before, img0 = browser.eval("location.hash"), canvas(browser)
    # left of centre: the control panel covers the canvas's right-hand side
    box = browser.eval("(() => { const r = document.getElementById('view').getBoundingClientRect();"
                       " return [r.x + r.width / 4, r.y + r.height / 2]; })()")
    assert browser.eval(f"document.elementFromPoint({box[0]}, {box[1]}).id") == "view"
    browser.do("mouse", action="drag", **{"from": box}, to=[box[0] + 60, box[1] + 25], steps=4)
    after = settled(browser, before)
    img1 = canvas(browser)
    assert img1.shape == img0.shape and psnr(img0, img1) < 30, "the drag should change the view"
    assert after["eye"] != "0.1,0.05,1.8" and after["look"] == "0,0,0", after  # orbits the look-at
    # the fragment holds the camera: a fresh load of the copied URL shows the same view
    copied = browser.eval("location.href")
    quiet(browser.open(copied, CONTROLS_VIEWPORT))
    assert psnr(canvas(browser), img1) >= MIN_DB
    mark = browser.eval("location.hash")
    browser.eval("document.getElementById('view').focus()")
    browser.do("key", key="ArrowLeft", delay_ms=50)
    assert settled(browser, mark)["eye"] != after["eye"]
    assert not browser.send("eval", js="0").problems()


def test_focal_slider_and_mode_switch(browser: Browser, server: ViewerServer, fields: Fields) -> None:
    url, src = served(server, fields, "ordered")
    row, col = 3.4, 2.7
    quiet(browser.open(f"{url}#{uv_hash(row, col, 'uvst')}", CONTROLS_VIEWPORT))
    img0 = canvas(browser)
    assert psnr(img0, render_uv_view(src, row, col, mode="uvst")) >= MIN_DB
    before = browser.eval("location.hash")
    browser.do("fill", selector="#disparity", value="1.5")  # refocus
    frag = settled(browser, before)
    assert float(frag["disparity"]) == 1.5, frag
    img1 = canvas(browser)
    want = render_uv_view(src, row, col, mode="uvst", disparity=1.5)
    assert psnr(img1, img0) < 30 and psnr(img1, want) >= MIN_DB
    before = browser.eval("location.hash")
    browser.do("select", selector="#mode", value="nearest")
    frag = settled(browser, before)
    assert frag["mode"] == "nearest", frag
    img2 = canvas(browser)
    want = render_uv_view(src, row, col, mode="nearest", disparity=1.5)
    assert psnr(img2, img1) < 40 and psnr(img2, want) >= MIN_DB
    assert not browser.send("eval", js="0").problems()


# -- errors ----------------------------------------------------------------------------------
def error_page(browser: Browser, url: str) -> str:
    """Load a page that must fail: the message is shown in a visible #error element and
    held in window.lightslab.error (never a blank canvas, never an uncaught exception)."""
    a = browser.open(url, (640, 480))
    msg = a.viewer_error or ""
    assert msg, "window.lightslab.error should name the problem"
    assert not a.page_errors, a.page_errors
    shown = browser.eval("""(() => {
        const e = document.getElementById('error');
        if (!e) return null;
        const r = e.getBoundingClientRect(), s = getComputedStyle(e);
        return {text: e.innerText, visible: r.width > 0 && r.height > 0 &&
                s.visibility !== 'hidden' && s.display !== 'none' && Number(s.opacity) > 0};
    })()""")
    assert shown is not None, "no #error element"
    assert shown["visible"], "the #error element is hidden"
    assert msg in shown["text"] or shown["text"].strip() in msg, (msg, shown["text"])
    return msg


def test_missing_file_shows_an_error(browser: Browser, server: ViewerServer, fields: Fields) -> None:
    url = server.add_path("missing", fields.root / "no-such-file.lfz")
    msg = error_page(browser, url)
    assert "no-such-file.lfz" in msg


def test_too_new_lfz_shows_an_error(browser: Browser, server: ViewerServer, fields: Fields) -> None:
    url = server.add_path("too-new", fields.root / "too-new.lfz")
    r = httpx.get(url + "api/lightfield.json")
    assert r.status_code == 422, (r.status_code, r.text)
    msg = error_page(browser, url)
    assert "too-new.lfz" in msg and "version" in msg, msg


def test_light_field_over_the_limits_shows_an_error(browser: Browser, server: ViewerServer,
                                                    fields: Fields) -> None:
    url, _ = served(server, fields, "raw")
    msg = error_page(browser, f"{url}?max_texture=16&max_layers=1")
    assert any(w in msg.lower() for w in ("texture", "limit", "large", "fit")), msg


# -- live fill-in ----------------------------------------------------------------------------
def views_in(browser: Browser) -> tuple[int, int] | None:
    """(views in, views in all) as the page's status line says it: "N of M views in"."""
    text = browser.eval("document.body.innerText")
    m = re.search(r"(\d+)\s+of\s+(\d+)\s+views", text)
    return (int(m.group(1)), int(m.group(2))) if m else None


def wait_for(what: str, fn: Any, timeout_s: float = 15.0) -> Any:
    deadline = time.monotonic() + timeout_s
    while True:
        v = fn()
        if v or time.monotonic() > deadline:
            assert v, f"timed out waiting for {what}"
            return v
        time.sleep(0.25)


def test_live_store_fills_in(browser: Browser, server: ViewerServer, fields: Fields,
                             tmp_path: Path) -> None:
    lf = fields.one
    store = LightFieldStore.create(tmp_path / "scan", lf.slabs, background_rgb=lf.background_rgb)
    order = [(iv, iu) for iv in range(NV) for iu in range(NU)]

    def write(views: list[tuple[int, int]]) -> None:
        for iv, iu in views:
            store.write_image(0, iv, iu, lf.samples[0][iv, iu], flush=False)
        store.flush()

    write(order[:20])
    url = server.add("live", lambda: StoreData(tmp_path / "scan", "scan"))
    quiet(browser.open(url, (900, 700)))
    assert views_in(browser) == (20, NV * NU)
    write(order[20:40])
    wait_for("40 of 64 views", lambda: views_in(browser) == (40, NV * NU))

    # a captured view at an integer uv position is that view's samples, whatever is missing
    iv, iu = order[30]
    check_uv(browser, url, lf, (iv, iu, "uvst", 0.0, 1))
    # a view captured while the page is open is fetched and drawn
    iv, iu = order[50]
    want = render_uv_view(lf, iv, iu, mode="uvst")
    load(browser, f"{url}?embed=1#{uv_hash(iv, iu, 'uvst')}")
    assert psnr(canvas(browser), want) < MIN_DB  # not in yet: background
    write(order[40:])

    def drawn() -> bool:
        browser.eval("window.lightslab.frame()")
        return psnr(canvas(browser), want) >= MIN_DB

    wait_for(f"view {iv},{iu} to be drawn", drawn)

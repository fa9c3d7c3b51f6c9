"""A real browser for the web viewer's tests and benchmark.

:class:`Browser` runs ``tests/web/driver.mjs`` (Node + playwright-core + the system's
headless Chromium on SwiftShader) and talks to it one JSON line per command;
:class:`ViewerServer` serves any number of light fields from one in-process uvicorn, each
under its own prefix (``http://127.0.0.1:P/NAME/``), so one browser and one server serve
a whole test session. :func:`missing_requirements` names what is not installed; the tests
fail on it (never skip).
"""

from __future__ import annotations

import base64
import contextlib
import json
import queue
import shutil
import socket
import subprocess
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

REPO = Path(__file__).resolve().parents[1]
DRIVER = REPO / "tests" / "web" / "driver.mjs"
STATIC = REPO / "lightslab" / "viewer" / "static"
PLAYWRIGHT = REPO / "web" / "node_modules" / "playwright-core"


def missing_requirements() -> str | None:
    """One line naming what the browser tests cannot run without, or None."""
    if shutil.which("node") is None:
        return "`node` not found on PATH (the viewer's tests and build need Node 20 and npm)"
    if shutil.which("chromium") is None:
        return "`chromium` not found on PATH (scripts/system-deps.sh installs it)"
    if not (PLAYWRIGHT / "package.json").is_file():
        return f"{PLAYWRIGHT.relative_to(REPO)} missing: run `npm install` in web/"
    for f in ("index.html", "viewer.js"):
        if not (STATIC / f).is_file():
            return f"{(STATIC / f).relative_to(REPO)} missing: run `npm run build` in web/"
    # a bundle older than its sources would test yesterday's page
    built = (STATIC / "viewer.js").stat().st_mtime
    newer = [p for p in (REPO / "web" / "src").glob("*.ts") if p.stat().st_mtime > built]
    if newer:
        return (f"lightslab/viewer/static/viewer.js is older than web/src/{newer[0].name}: "
                "run `npm run build` in web/")
    return None


class BrowserError(RuntimeError):
    """The driver failed, timed out or died."""


@dataclass
class Answer:
    """One driver answer (see driver.mjs)."""

    ok: bool
    result: Any
    error: str | None
    console: list[dict[str, str]]
    page_errors: list[str]
    lightslab: dict[str, Any] | None

    @property
    def viewer_error(self) -> str | None:
        return None if self.lightslab is None else self.lightslab.get("error")

    @property
    def info(self) -> dict[str, Any]:
        return {} if self.lightslab is None else (self.lightslab.get("info") or {})

    def problems(self) -> list[str]:
        """Console errors and warnings and page errors: a normal load has none.

        Left out: ANGLE's performance notes ("GL Driver Message (OpenGL, Performance, ...):
        GPU stall due to ReadPixels"), which the browser's own software compositor causes
        whenever it presents a WebGL canvas on SwiftShader; they are not the page's.
        """
        out = [f"{m['type']}: {m['text']} ({m.get('url', '')})" for m in self.console
               if m["type"] in ("error", "warning", "assert") and not _driver_note(m["text"])]
        return out + [f"page error: {e}" for e in self.page_errors]


def _driver_note(text: str) -> bool:
    return "GL Driver Message (OpenGL, Performance" in text


# Show another view of the loaded page: a new fragment, the page's hashchange handler, then
# one synchronous frame (our listener runs after the page's, which was added first). Mode
# depth fetches its data the first time it is shown: then wait for it and draw again.
_HASH_JS = """(async (h) => {
    const L = window.lightslab;
    if (location.hash !== h) {
        await new Promise((r) => {
            window.addEventListener('hashchange', () => r(null), {once: true});
            location.hash = h;
        });
    }
    if (!L.error) L.frame();
    if (L.info.depth === 'loading') {
        while (L.info.depth === 'loading' && !L.error) await new Promise((r) => setTimeout(r, 20));
        if (!L.error) L.frame();
    }
    return {status: null, ready_error: null};
})(%s)"""


class Browser:
    """One headless Chromium, driven over the driver's stdin/stdout."""

    def __init__(self, timeout_s: float = 60.0) -> None:
        self.timeout_s = timeout_s
        self._page: tuple[str, tuple[int, int]] | None = None  # (URL before '#', viewport)
        self._proc = subprocess.Popen(
            ["node", str(DRIVER)], cwd=REPO, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
            stderr=subprocess.PIPE, text=True, bufsize=1)
        self._lines: queue.Queue[str | None] = queue.Queue()
        self._stderr: list[str] = []
        # reader threads: a hung or dead browser becomes a timeout, never a hung test
        self._pumps = [threading.Thread(target=self._pump_stdout, daemon=True),
                       threading.Thread(target=self._pump_stderr, daemon=True)]
        for t in self._pumps:
            t.start()

    def _pump_stdout(self) -> None:
        assert self._proc.stdout is not None
        for line in self._proc.stdout:
            self._lines.put(line)
        self._lines.put(None)

    def _pump_stderr(self) -> None:
        assert self._proc.stderr is not None
        for line in self._proc.stderr:
            self._stderr.append(line.rstrip())
            del self._stderr[:-40]

    def _died(self, what: str) -> BrowserError:
        tail = " | ".join(self._stderr[-5:])
        return BrowserError(f"browser driver {what}" + (f": {tail}" if tail else ""))

    def send(self, op: str, timeout_s: float | None = None, **args: Any) -> Answer:
        """Run one command; the answer even when the command failed (``ok`` false)."""
        if self._proc.poll() is not None or self._proc.stdin is None:
            raise self._died(f"exited ({self._proc.returncode})")
        try:
            self._proc.stdin.write(json.dumps({"op": op, **args}) + "\n")
            self._proc.stdin.flush()
        except OSError as exc:
            raise self._died(f"stdin closed ({exc})") from exc
        try:
            line = self._lines.get(timeout=timeout_s or self.timeout_s)
        except queue.Empty:
            self.close()
            raise self._died(f"gave no answer to {op} in {timeout_s or self.timeout_s:.0f} s") from None
        if line is None:
            raise self._died("exited")
        a = json.loads(line)
        return Answer(a["ok"], a["result"], a["error"], a["console"], a["page_errors"],
                      a["lightslab"])

    def do(self, op: str, **args: Any) -> Answer:
        """Like :meth:`send`, raising when the command itself failed."""
        a = self.send(op, **args)
        if not a.ok:
            raise BrowserError(f"{op} failed: {a.error}")
        return a

    def open(self, url: str, viewport: tuple[int, int] = (800, 600), timeout_s: float = 45.0) -> Answer:
        """Load ``url`` in a fresh context and wait for ``window.lightslab.ready``."""
        self._page = None
        a = self.do("open", url=url, viewport=list(viewport), timeout_ms=int(timeout_s * 1000),
                    timeout_s=timeout_s + 15)
        if a.viewer_error is None:
            self._page = (url.partition("#")[0], viewport)
        return a

    def show(self, url: str, viewport: tuple[int, int] = (800, 600), timeout_s: float = 45.0) -> Answer:
        """Like :meth:`open`, but when only the fragment differs from the page shown, change
        the fragment and draw instead of reloading: the page keeps its data and its compiled
        shader (compiling one on SwiftShader takes seconds)."""
        base, _, frag = url.partition("#")
        if self._page != (base, viewport):
            return self.open(url, viewport, timeout_s)
        return self.do("eval", js=_HASH_JS % json.dumps("#" + frag))

    def pixels(self) -> NDArray[np.uint8]:
        """The canvas as (H, W, 4) RGBA, top row first."""
        r = self.do("pixels").result
        flat = np.frombuffer(base64.b64decode(r["rgba"]), np.uint8)
        w = int(r["width"])
        return flat.reshape(-1, w, 4)

    def eval(self, js: str) -> Any:
        return self.do("eval", js=js).result

    def close(self) -> None:
        p = self._proc
        if p.poll() is None:
            try:
                assert p.stdin is not None
                p.stdin.write('{"op": "quit"}\n')
                p.stdin.close()
                p.wait(timeout=10)
            except (OSError, subprocess.TimeoutExpired):
                p.kill()
                p.wait()
        for t in self._pumps:  # they end at EOF, now that the driver has exited
            t.join(timeout=5)
        for pipe in (p.stdin, p.stdout, p.stderr):
            if pipe is not None:
                with contextlib.suppress(OSError):
                    pipe.close()

    def __enter__(self) -> Browser:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass
class ViewerServer:
    """The viewer's app (``lightslab.viewer.viewer_app``) for several light fields at once,
    one per prefix, in a uvicorn thread on a free port."""

    host: str = "127.0.0.1"
    _apps: Any = field(default=None, repr=False)
    _server: Any = field(default=None, repr=False)
    _thread: threading.Thread | None = field(default=None, repr=False)
    port: int = 0

    def start(self) -> ViewerServer:
        import uvicorn
        from starlette.applications import Starlette

        self._apps = Starlette(routes=[])
        sock = socket.socket()
        sock.bind((self.host, 0))
        sock.listen(128)
        self.port = int(sock.getsockname()[1])
        self._server = uvicorn.Server(uvicorn.Config(self._apps, log_level="warning",
                                                     access_log=False, lifespan="off"))
        self._thread = threading.Thread(target=self._server.run, kwargs={"sockets": [sock]},
                                        daemon=True)
        self._thread.start()
        deadline = time.monotonic() + 20
        while not self._server.started:
            if time.monotonic() > deadline or not self._thread.is_alive():
                raise RuntimeError("viewer server did not start")
            time.sleep(0.02)
        return self

    def add(self, name: str, loader: Callable[[], Any]) -> str:
        """Serve ``loader``'s light field (a ``ViewerData``) at the returned URL."""
        from starlette.routing import Mount

        from lightslab.viewer import viewer_app

        # the router reads its route list per request, so mounts may come and go live
        self._apps.router.routes.append(Mount(f"/{name}", app=viewer_app(loader)))
        return f"http://{self.host}:{self.port}/{name}/"

    def add_path(self, name: str, path: Path) -> str:
        """Serve what ``lightslab view PATH`` serves (a missing or unreadable file answers
        the API's error JSON, as the command would refuse it)."""
        from lightslab.cli._view import viewer_data_for

        return self.add(name, lambda: viewer_data_for(path))

    def stop(self) -> None:
        if self._server is not None:
            self._server.should_exit = True
        if self._thread is not None:
            self._thread.join(timeout=10)


def psnr(a: NDArray[Any], b: NDArray[Any]) -> float:
    """PSNR (dB) of two images' RGB channels (``inf`` when equal)."""
    d = a[..., :3].astype(np.float64) - b[..., :3].astype(np.float64)
    mse = float(np.mean(d * d))
    return float("inf") if mse == 0 else 10.0 * float(np.log10(255.0**2 / mse))


def cam_fragment(camera: Any) -> str:
    """``cam=fx,fy,cx,cy,W,H,<top three rows of T_world_cam>`` for a PinholeCamera."""
    T = np.asarray(camera.T_world_cam, dtype=np.float64)[:3].ravel()
    vals = [camera.fx, camera.fy, camera.cx, camera.cy]
    head = [repr(float(v)) for v in vals] + [str(int(camera.width)), str(int(camera.height))]
    return "cam=" + ",".join(head + [repr(float(v)) for v in T])


def open_browser() -> Iterator[Browser]:
    """The body of a ``browser`` fixture: one :class:`Browser`, or the test fails (never
    skips) naming what is not installed."""
    reason = missing_requirements()
    if reason:
        import pytest

        pytest.fail(f"browser tests cannot run: {reason}", pytrace=False)
    with Browser() as b:
        yield b


def quiet(a: Answer) -> Answer:
    """A normal load draws without any viewer error or console complaint."""
    assert a.viewer_error is None, a.viewer_error
    assert a.result["ready_error"] is None, a.result["ready_error"]
    assert not a.problems(), a.problems()
    return a


def canvas(browser: Browser) -> NDArray[np.uint8]:
    """The page's canvas as RGB."""
    return browser.pixels()[..., :3]


def uv_hash(row: float, col: float, mode: str, disparity: float = 0.0, aperture: int = 1,
            slab: int = 0) -> str:
    """The fragment that puts the page's eye on uv sample ``(row, col)`` of ``slab``."""
    return f"uv={row:g},{col:g}&mode={mode}&disparity={disparity:g}&aperture={aperture}&slab={slab}"

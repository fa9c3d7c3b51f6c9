"""The browser viewer's HTTP side: the page's static files and the API of
``docs/viewer-api.md`` over a light field, a ``.lfz`` file's VQ form or a scan in progress,
with the per-sample depth of mode ``depth`` where the light field carries it.

The server does the paper's stage 1 (whoever builds a :class:`SourceData` has already read
and entropy-decoded the file); what it sends is the compressed form itself, which the page
dequantises in its fragment shader (stage 2). Binary bodies are little-endian, C order.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray
from starlette.applications import Starlette
from starlette.concurrency import run_in_threadpool
from starlette.requests import Request
from starlette.responses import HTMLResponse, JSONResponse, Response
from starlette.routing import Mount, Route
from starlette.staticfiles import StaticFiles

from lightslab.lightfield import (
    LightField,
    LightFieldStore,
    LightSlab,
    LightslabError,
    SlabDepth,
    VQSource,
)

from . import _kernels as kn

API_FORMAT = "lightslab-web"
API_VERSION = 1
STATIC_DIR = Path(str(resources.files("lightslab.viewer") / "static"))
BUNDLE = "viewer.js"


class ViewerDataError(LightslabError):
    """A light field the viewer cannot serve; ``status`` is the HTTP status to answer."""

    def __init__(self, message: str, status: int = 422) -> None:
        super().__init__(message)
        self.status = status


class ViewerData(Protocol):
    """What the page reads. Methods raise :class:`ViewerDataError` for bad requests."""

    def manifest(self) -> dict[str, Any]: ...
    def raw(self, k: int, views: list[int] | None) -> bytes: ...
    def codebook(self, j: int) -> bytes: ...
    def indices(self, j: int, k: int) -> bytes: ...
    def refs(self, k: int) -> bytes: ...
    def entries(self, k: int) -> bytes: ...
    def depth(self, k: int) -> bytes: ...


def depth_model() -> dict[str, Any]:
    """The constants of the CPU kernel's mode ``depth`` (``_kernels._depth_sample``) that the
    page's shader repeats, so both draw the same image."""
    return {"fixed_point_iters": int(kn.DEPTH_FIXED_POINT_ITERS),
            "vis_sigma": float(kn.DEPTH_VIS_SIGMA)}


def depth_bytes(d: SlabDepth) -> bytes:
    """One slab's depth as the API sends it: float32 little-endian ``(NV, NU, NT, NS, 2)``,
    (disparity, confidence) per sample."""
    return np.ascontiguousarray(np.stack([d.disparity, d.confidence], axis=-1), "<f4").tobytes()


def _quad(q: Any) -> dict[str, Any]:
    return {
        "plane": q.plane.tolist(),
        "M": q.M.tolist(),
        "M_inv": q.M_inv.tolist(),
        "tex_edges": q.tex_edges.tolist(),
        "corners_xyzw": q.corners_xyzw.tolist(),
    }


def slab_json(slab: LightSlab, captured: NDArray[np.bool_] | None = None,
              has_depth: bool = False) -> dict[str, Any]:
    """One slab's geometry as the page needs it (see ``docs/viewer-api.md``); ``has_depth``:
    ``api/depth/{k}.bin`` serves its per-sample depth."""
    (su, ou), (sv, ov) = slab.uv_index_affine()
    (ss, os_), (st, ot) = slab.st_index_affine()
    nv, nu = slab.shape[:2]
    mask = np.ones((nv, nu), bool) if captured is None else captured
    return {
        "name": slab.name,
        "shape": list(slab.shape),
        "uv": _quad(slab.uv),
        "st": _quad(slab.st),
        "uv_index_affine": [su, ou, sv, ov],
        "st_index_affine": [ss, os_, st, ot],
        "disparity_signs": list(slab.disparity_signs()),
        "disparity_steps": list(slab.disparity_steps()),
        "uv_side_of_st": float(slab.uv.centroid_xyzw() @ slab.st.plane),
        "captured": "".join("1" if b else "0" for b in mask.ravel()),
        "depth": bool(has_depth),
    }


def _index(i: int, n: int, what: str) -> int:
    if not 0 <= i < n:
        raise ViewerDataError(f"{what} {i} out of range (0..{n - 1})", 404)
    return i


def _u16(a: NDArray[np.integer]) -> bytes:
    return np.ascontiguousarray(a, dtype="<u2").tobytes()


def _no_depth(name: str, k: int) -> ViewerDataError:
    return ViewerDataError(
        f"{name}: slab {k} has no depth channel (run `lightslab depth` on the light field; "
        "mode depth needs it)", 404)


def _views(slab: LightSlab, views: list[int] | None) -> list[tuple[int, int]] | None:
    if views is None:
        return None
    nv, nu = slab.shape[:2]
    return [divmod(_index(i, nv * nu, "view"), nu) for i in views]


@dataclass
class SourceData:
    """A stored light field (raw samples) or the VQ form of a ``.lfz`` file; ``layout``
    names the ``.lfz`` mode (``raw`` for samples)."""

    source: LightField | VQSource
    name: str
    layout: str = "raw"
    _cache: dict[tuple[Any, ...], bytes] = field(default_factory=dict, repr=False)
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def _vq(self) -> VQSource:
        if not isinstance(self.source, VQSource):
            raise ViewerDataError(f"{self.name} holds raw samples, not a VQ form", 404)
        return self.source

    def _cached(self, key: tuple[Any, ...], make: Callable[[], bytes]) -> bytes:
        with self._lock:
            body = self._cache.get(key)
            if body is None:
                body = self._cache[key] = make()
            return body

    def _depths(self) -> list[SlabDepth | None]:
        # a LightField's own channel, or the one read_lfz attaches to a VQSource
        d = getattr(self.source, "depth", None)
        per = list(d) if d is not None else []
        return per + [None] * (len(self.source.slabs) - len(per))

    def manifest(self) -> dict[str, Any]:
        src = self.source
        n_views = sum(s.shape[0] * s.shape[1] for s in src.slabs)
        depths = self._depths()
        out: dict[str, Any] = {
            "format": API_FORMAT, "version": API_VERSION, "name": self.name,
            "kind": "vq" if isinstance(src, VQSource) else "raw", "layout": self.layout,
            "background_rgb": [int(c) for c in src.background_rgb], "live": False,
            "revision": 0, "views_in": n_views, "views_total": n_views,
            "slabs": [slab_json(s, has_depth=d is not None) for s, d in zip(src.slabs, depths, strict=True)],
            "stages": [], "prediction": None,
            "depth_bytes": int(sum(8 * d.disparity.size for d in depths if d is not None)),
            "depth_model": depth_model(),
        }
        if isinstance(src, LightField):
            out["bytes"] = int(sum(3 * np.prod(s.shape) for s in src.slabs))
            return out
        nbytes = 0
        for j, stage in enumerate(src.stages):
            rows, cols = zip(*(src.shifts(j, k) for k in range(len(src.slabs))), strict=True)
            out["stages"].append({
                "tile": list(stage.tile), "n_codewords": stage.n_codewords,
                "shift_row": [np.asarray(r).tolist() for r in rows],
                "shift_col": [np.asarray(c).tolist() for c in cols],
                "grid": [list(ix.shape) for ix in stage.indices],
            })
            nbytes += 2 * stage.codebook.size + sum(2 * ix.size for ix in stage.indices)
        pred = src.prediction
        if pred is not None:
            out["prediction"] = {
                "block_uv": pred.block_uv, "block_st": pred.block_st, "n_disp": pred.n_disp,
                "phase_step": pred.phase_step,
                "ref_uv": [np.asarray(r).tolist() for r in pred.ref_uv],
                "grid": [list(e.shape) for e in pred.entries],
            }
            nbytes += sum(r.size for r in pred.refs) + sum(2 * e.size for e in pred.entries)
        out["bytes"] = int(nbytes)
        return out

    def raw(self, k: int, views: list[int] | None) -> bytes:
        src = self.source
        if not isinstance(src, LightField):
            raise ViewerDataError(f"{self.name} is a VQ form; read its codebooks and indices", 404)
        _index(k, len(src.slabs), "slab")
        sel = _views(src.slabs[k], views)
        arr = src.samples[k]
        if sel is None:
            return self._cached(("raw", k), lambda: np.ascontiguousarray(arr[..., :3], np.uint8).tobytes())
        return b"".join(np.ascontiguousarray(arr[iv, iu][..., :3], np.uint8).tobytes() for iv, iu in sel)

    def codebook(self, j: int) -> bytes:
        vq = self._vq()
        stage = vq.stages[_index(j, len(vq.stages), "stage")]
        return self._cached(("cb", j), lambda: np.ascontiguousarray(stage.codebook, "<i2").tobytes())

    def indices(self, j: int, k: int) -> bytes:
        vq = self._vq()
        stage = vq.stages[_index(j, len(vq.stages), "stage")]
        ix = stage.indices[_index(k, len(vq.slabs), "slab")]
        return self._cached(("ix", j, k), lambda: _u16(ix))

    def _pred(self) -> Any:
        pred = self._vq().prediction
        if pred is None:
            raise ViewerDataError(f"{self.name} has no view prediction", 404)
        return pred

    def refs(self, k: int) -> bytes:
        pred = self._pred()
        r = pred.refs[_index(k, len(pred.refs), "slab")]
        return self._cached(("refs", k), lambda: np.ascontiguousarray(r[..., :3], np.uint8).tobytes())

    def entries(self, k: int) -> bytes:
        pred = self._pred()
        e = pred.entries[_index(k, len(pred.entries), "slab")]
        return self._cached(("ent", k), lambda: _u16(e))

    def depth(self, k: int) -> bytes:
        d = self._depths()[_index(k, len(self.source.slabs), "slab")]
        if d is None:
            raise _no_depth(self.name, k)
        return self._cached(("depth", k), lambda: depth_bytes(d))


@dataclass
class StoreData:
    """A light field store that may still be filling in (a scan in progress): every
    manifest re-reads the store's own manifest, so views appear as they are written."""

    path: Path
    name: str = ""
    live: bool = True

    def _open(self) -> LightFieldStore:
        try:
            return LightFieldStore.open(self.path, "r")
        except FileNotFoundError as exc:
            raise ViewerDataError(f"{self.path}: no light field store here ({exc})", 404) from exc
        except ValueError as exc:
            raise ViewerDataError(str(exc), 422) from exc

    @staticmethod
    def _captured(store: LightFieldStore) -> list[NDArray[np.bool_]]:
        masks = [np.ones(s.shape[:2], bool) for s in store.slabs]
        for k, iv, iu in store.missing_images():
            masks[k][iv, iu] = False
        return masks

    def manifest(self) -> dict[str, Any]:
        store = self._open()
        masks = self._captured(store)
        total = sum(m.size for m in masks)
        got = sum(int(m.sum()) for m in masks)
        live = self.live and got < total and not store.metadata.get("complete", False)
        has = [store.has_depth(k) for k in range(len(store.slabs))]
        return {
            "format": API_FORMAT, "version": API_VERSION, "name": self.name or self.path.name,
            "kind": "raw", "layout": "raw",
            "background_rgb": [int(c) for c in store.background_rgb], "live": bool(live),
            "revision": got, "views_in": got, "views_total": total,
            "bytes": int(sum(3 * np.prod(s.shape) for s in store.slabs)),
            "slabs": [slab_json(s, m, h) for s, m, h in zip(store.slabs, masks, has, strict=True)],
            "stages": [], "prediction": None,
            "depth_bytes": int(sum(8 * np.prod(s.shape) for s, h in zip(store.slabs, has, strict=True) if h)),
            "depth_model": depth_model(),
        }

    def raw(self, k: int, views: list[int] | None) -> bytes:
        store = self._open()
        _index(k, len(store.slabs), "slab")
        sel = _views(store.slabs[k], views)
        if sel is None:
            return store.read_slab(k, verify=False, allow_missing=True).tobytes()
        out = []
        for iv, iu in sel:
            if not store.has_image(k, iv, iu):
                raise ViewerDataError(f"{store.image_name(k, iv, iu)} is not captured yet", 404)
            out.append(store.read_image(k, iv, iu).tobytes())
        return b"".join(out)

    def depth(self, k: int) -> bytes:
        store = self._open()
        _index(k, len(store.slabs), "slab")
        try:
            d = store.read_depth(k)  # checked against its checksums
        except (ValueError, OSError) as exc:
            raise ViewerDataError(str(exc), 422) from exc
        if d is None:
            raise _no_depth(self.name or self.path.name, k)
        return depth_bytes(d)

    def _none(self) -> bytes:
        raise ViewerDataError(f"{self.name or self.path.name} holds raw samples, not a VQ form", 404)

    def codebook(self, j: int) -> bytes:
        return self._none()

    def indices(self, j: int, k: int) -> bytes:
        return self._none()

    def refs(self, k: int) -> bytes:
        return self._none()

    def entries(self, k: int) -> bytes:
        return self._none()


Loader = Callable[[], ViewerData]


def _error(message: str, status: int) -> JSONResponse:
    return JSONResponse({"error": message}, status_code=status)


def _bin(body: bytes) -> Response:
    return Response(body, media_type="application/octet-stream",
                    headers={"Cache-Control": "no-store"})


def _int(request: Request, name: str) -> int:
    return int(request.path_params[name])


def _view_list(request: Request) -> list[int] | None:
    q = request.query_params.get("views")
    if q is None:
        return None
    try:
        return [int(v) for v in q.split(",") if v.strip()]
    except ValueError:
        raise ViewerDataError(f"views={q!r}: expected comma-separated view numbers", 400) from None


def _index_page() -> Response:
    index = STATIC_DIR / "index.html"
    if not (index.is_file() and (STATIC_DIR / BUNDLE).is_file()):
        return HTMLResponse(
            "<!doctype html><title>lightslab viewer</title><p id=error>The viewer's browser "
            "bundle is not built: run <code>make setup</code> (it needs Node and npm).</p>",
            status_code=503)
    return HTMLResponse(index.read_text(encoding="utf-8"), headers={"Cache-Control": "no-store"})


def viewer_app(loader: Loader) -> Starlette:
    """The viewer's ASGI app: the page at ``/`` and the API under ``/api/``. ``loader`` is
    called on every manifest request (it may return a new light field each time, or raise
    :class:`ViewerDataError`); binary requests reuse the last one it returned."""
    state: dict[str, ViewerData] = {}

    def data() -> ViewerData:
        d = state.get("data")
        if d is None:
            d = state["data"] = loader()
        return d

    def endpoint(fn: Callable[[Request], bytes | dict[str, Any]]) -> Callable[[Request], Any]:
        def run(request: Request) -> Response:
            try:
                body = fn(request)
            except ViewerDataError as exc:
                return _error(str(exc), exc.status)
            if isinstance(body, dict):
                return JSONResponse(body, headers={"Cache-Control": "no-store"})
            return _bin(body)

        async def handle(request: Request) -> Response:
            return await run_in_threadpool(run, request)
        return handle

    def manifest(request: Request) -> dict[str, Any]:
        state["data"] = loader()
        return state["data"].manifest()

    async def not_found(request: Request) -> Response:
        return _error(f"no such viewer API path: /api/{request.path_params['rest']}", 404)

    async def index(request: Request) -> Response:
        return _index_page()

    api = [
        Route("/lightfield.json", endpoint(manifest)),
        Route("/raw/{k:int}.bin", endpoint(lambda r: data().raw(_int(r, "k"), _view_list(r)))),
        Route("/stage/{j:int}/codebook.bin", endpoint(lambda r: data().codebook(_int(r, "j")))),
        Route("/stage/{j:int}/indices/{k:int}.bin",
              endpoint(lambda r: data().indices(_int(r, "j"), _int(r, "k")))),
        Route("/prediction/{k:int}/refs.bin", endpoint(lambda r: data().refs(_int(r, "k")))),
        Route("/prediction/{k:int}/entries.bin", endpoint(lambda r: data().entries(_int(r, "k")))),
        Route("/depth/{k:int}.bin", endpoint(lambda r: data().depth(_int(r, "k")))),
        Route("/{rest:path}", not_found),
    ]
    routes: list[Any] = [Route("/", index), Route("/index.html", index), Mount("/api", routes=api)]
    if STATIC_DIR.is_dir():
        routes.append(Mount("/", app=StaticFiles(directory=STATIC_DIR, check_dir=False)))
    return Starlette(routes=routes)

"""The daemon's REST API (FastAPI + uvicorn) over a :class:`Service`.

Endpoints: ``GET /status``, ``GET /events`` (Server-Sent Events), ``POST /scans``,
``GET /scans``, ``GET /scans/{scan_id}`` and ``POST /pause|/resume|/abort|/estop|/reset``;
the OpenAPI schema is at ``/openapi.json``, docs at ``/docs``. Every ``POST`` needs
``Authorization: Bearer <token>`` (see :func:`ensure_token`); ``GET`` needs it only from
non-loopback clients. Errors are JSON ``{"detail": ...}``: 401 (token), 404
(:class:`NotFound`), 409 (:class:`StateConflict`), 422 (:class:`RecipeError` or a bad
body), 400 (any other :class:`DaemonError`), 413 (body over 1 MiB).

Service calls are synchronous, so the endpoints are plain ``def`` and run in the
threadpool; the SSE streams poll ``events_since`` in worker threads of their own limiter so
that open streams never take the threads ``GET /status`` needs. ``GET /status`` from a
loopback client skips FastAPI altogether (:class:`_StatusFastPath`), and uvicorn runs on
uvloop with the httptools parser: a client polling status costs the scan little CPU.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import signal
import socket
import threading
import time
from collections.abc import AsyncIterator, Generator
from types import FrameType
from typing import Annotated, Any

import anyio
import anyio.to_thread
import uvicorn
from fastapi import Depends, FastAPI, Header, Query, Request
from fastapi.responses import JSONResponse
from fastapi.routing import APIRoute
from pydantic import BaseModel, ConfigDict, Field
from sse_starlette import EventSourceResponse, ServerSentEvent
from starlette.routing import Match

from ._auth import auth_dependencies, ensure_token, is_loopback
from ._models import (
    DaemonError,
    Event,
    NotFound,
    RecipeError,
    ScanRecord,
    ScanRequest,
    Service,
    StateConflict,
    Status,
)
from ._viewer import daemon_viewer

__all__ = ["DEFAULT_HOST", "DEFAULT_PORT", "ErrorBody", "ResumeRequest", "ServerThread",
           "create_app", "ensure_token", "run_server"]

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8740
POLL_S = 1.0  # events_since wait; also how fast a stream notices shutdown
PING_S = 10.0  # SSE keep-alive comment interval
SSE_SEND_TIMEOUT_S = 30.0  # a client that stops reading is dropped
SSE_THREADS = 64  # streams polling at once; more streams wait, /status never does
MAX_BODY_BYTES = 1 << 20
GRACEFUL_SHUTDOWN_S = 3  # uvicorn cancels whatever is still running after this

_log = logging.getLogger(__name__)
_API_DOC = ("Control and watch the lightslab acquisition daemon. Every POST needs "
            "`Authorization: Bearer <token>` (the token is in STATE_DIR/token); GETs need it "
            "only from other machines. Errors are `{\"detail\": ...}`.")


class ErrorBody(BaseModel):
    """Every error response. ``detail`` is one line (for a recipe it names
    ``file:line:column``), or FastAPI's list of problems when the body does not validate."""

    detail: str | list[dict[str, Any]]


class ResumeRequest(BaseModel):
    """``POST /resume`` body (optional): resume this scan (e.g. an interrupted one)."""

    model_config = ConfigDict(extra="forbid")
    scan_id: str | None = Field(default=None, description="scan to resume; default: the current one")


_ERRORS = {
    400: "refused by the daemon",
    401: "missing or wrong bearer token",
    404: "no such scan",
    409: "not allowed in the current state",
    422: "the request does not validate, or (POST /scans) a bad recipe: detail names file:line:column",
}


def _responses(*codes: int) -> dict[int | str, dict[str, Any]]:
    return {code: {"model": ErrorBody, "description": _ERRORS[code]} for code in codes}


def _check_scan_request(request: ScanRequest) -> None:
    """Exactly one recipe source (``recipe_path`` may name a ``recipe_yaml``)."""
    given = [name for name in ("recipe", "recipe_yaml") if getattr(request, name) is not None]
    if request.recipe_path is not None and request.recipe_yaml is None:
        given.append("recipe_path")
    if len(given) != 1:
        got = ", ".join(given) if given else "none"
        raise RecipeError(f"POST /scans: give exactly one of recipe, recipe_yaml or recipe_path (got {got})")


def _sse(event: Event) -> ServerSentEvent:
    return ServerSentEvent(data=event.model_dump_json(), event=event.kind, id=str(event.id))


def _last_event_id(service: Service) -> int:
    """The id of the newest event (0 if none is held)."""
    method = getattr(service, "last_event_id", None)  # cheap path if the service offers it
    if callable(method):
        newest: Any = method()
        return int(newest)
    held = service.events_since(0, timeout_s=0.0)
    return held[-1].id if held else 0


def _snapshot_event(service: Service) -> Event:
    """A ``progress`` event with the current status, numbered as the newest held event so
    that a reconnect from it misses nothing. Last id first: an event that lands between the
    two calls is then sent again rather than lost."""
    last = _last_event_id(service)
    status = service.status()
    return Event(id=last, kind="progress", time=status.updated_at or time.time(),
                 data=status.model_dump(mode="json"))


async def _event_stream(service: Service, last_id: int, first: Event | None,
                        shutdown: threading.Event, limiter: anyio.CapacityLimiter
                        ) -> AsyncIterator[ServerSentEvent]:
    if first is not None:
        yield _sse(first)
    poll = functools.partial(service.events_since, timeout_s=POLL_S)
    while not shutdown.is_set():
        started = time.monotonic()
        try:
            # abandon_on_cancel: a disconnect or shutdown need not wait for the poll.
            batch = await anyio.to_thread.run_sync(poll, last_id, limiter=limiter,
                                                   abandon_on_cancel=True)
        except Exception:
            _log.exception("events_since failed; closing the event stream")
            return
        for event in batch:
            if event.id > last_id:
                yield _sse(event)
                last_id = event.id
        if not batch and time.monotonic() - started < POLL_S / 10:
            await anyio.sleep(POLL_S / 10)  # a service that does not wait must not spin us


class _StatusFastPath:
    """``GET /status`` from a loopback client (which needs no token), answered before
    FastAPI's routing, dependency solving and response-model validation. Those cost about
    0.2 ms of CPU a request, and under a client polling at 200 Hz during a scan in the same
    process that CPU and the interpreter lock it holds are taken from the scan. The body is
    the same ``Status`` JSON the route returns; every other request goes to the app (and
    the route still documents ``/status`` in the OpenAPI schema)."""

    def __init__(self, app: Any, service: Service) -> None:
        self.app = app
        self.service = service

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        if scope["type"] == "http" and scope["path"] == "/status" and scope["method"] == "GET":
            client = scope.get("client")
            if is_loopback(client[0] if client else None):
                body = self.service.status().model_dump_json().encode()
                await send({"type": "http.response.start", "status": 200,
                            "headers": [(b"content-type", b"application/json"),
                                        (b"content-length", str(len(body)).encode())]})
                await send({"type": "http.response.body", "body": body})
                return
        await self.app(scope, receive, send)


def create_app(service: Service, token: str, *, shutdown: threading.Event | None = None) -> FastAPI:
    """The FastAPI app over ``service``. ``token`` guards every ``POST`` (and ``GET`` from
    non-loopback clients). Setting ``shutdown`` ends the open event streams (within
    :data:`POLL_S`); :class:`ServerThread` and :func:`run_server` set it on stop."""
    if not token:
        raise DaemonError("create_app: the API token is empty")
    stop_streams = shutdown if shutdown is not None else threading.Event()
    sse_limiter = anyio.CapacityLimiter(SSE_THREADS)
    app = FastAPI(title="lightslab daemon", version="1", description=_API_DOC,
                  max_body_size=MAX_BODY_BYTES)

    require_token, require_read = auth_dependencies(token)

    def on_error(status_code: int):
        async def handler(request: Request, exc: Exception) -> JSONResponse:
            return JSONResponse({"detail": str(exc)}, status_code=status_code)
        return handler

    # Starlette picks the handler of the most specific class in the exception's MRO.
    for exc_type, code in ((StateConflict, 409), (NotFound, 404), (RecipeError, 422), (DaemonError, 400)):
        app.add_exception_handler(exc_type, on_error(code))

    async def method_not_allowed(request: Request, exc: Exception) -> JSONResponse:
        # Starlette's Allow lists only the first route of the path (GET /scans, not POST).
        methods = sorted({method for route in app.routes if isinstance(route, APIRoute)
                          and route.matches(request.scope)[0] != Match.NONE
                          for method in route.methods or ()})
        return JSONResponse({"detail": "Method Not Allowed"}, status_code=405,
                            headers={"Allow": ", ".join(methods)})

    app.add_exception_handler(405, method_not_allowed)

    read, write = [Depends(require_read)], [Depends(require_token)]

    @app.get("/status", response_model=Status, dependencies=read, responses=_responses(401),
             summary="Current status snapshot")
    async def get_status() -> Status:
        # On the event loop: a snapshot costs microseconds and never touches a device, and
        # the threadpool hop of a plain def doubled the CPU of each request, which a scan
        # running in the same process paid for under load.
        return service.status()

    @app.get("/scans", response_model=list[ScanRecord], dependencies=read, responses=_responses(401),
             summary="All scans, oldest first")
    def list_scans() -> list[ScanRecord]:
        return service.list_scans()

    @app.get("/scans/{scan_id}", response_model=ScanRecord, dependencies=read,
             responses=_responses(401, 404), summary="One scan")
    def get_scan(scan_id: str) -> ScanRecord:
        return service.get_scan(scan_id)

    @app.post("/scans", response_model=ScanRecord, status_code=201, dependencies=write,
              responses=_responses(400, 401, 409, 422), summary="Start a scan")
    def start_scan(request: ScanRequest) -> ScanRecord:
        _check_scan_request(request)
        return service.start_scan(request)

    @app.post("/pause", response_model=Status, dependencies=write, responses=_responses(400, 401, 409),
              summary="Pause after the current image")
    def pause() -> Status:
        return service.pause()

    @app.post("/resume", response_model=Status, dependencies=write,
              responses=_responses(400, 401, 404, 409, 422), summary="Resume a paused or interrupted scan")
    def resume(body: ResumeRequest | None = None) -> Status:
        return service.resume(body.scan_id if body is not None else None)

    @app.post("/abort", response_model=Status, dependencies=write, responses=_responses(400, 401, 409),
              summary="Abort the scan")
    def abort() -> Status:
        return service.abort()

    @app.post("/estop", response_model=Status, dependencies=write, responses=_responses(400, 401, 409),
              summary="Emergency stop: halt all motion now")
    def estop() -> Status:
        return service.estop()

    @app.post("/reset", response_model=Status, dependencies=write, responses=_responses(400, 401, 409),
              summary="Clear a fault or e-stop")
    def reset() -> Status:
        return service.reset()

    sse_doc = ("Server-Sent Events: `id` = event id, `event` = kind (transition, progress, log), "
               "`data` = the Event as JSON. With `Last-Event-ID` (header) or `last_event_id` "
               "(query) the events after it still held are replayed first; without, the "
               "stream starts with one `progress` event carrying the current status.")

    @app.get("/events", dependencies=read, response_class=EventSourceResponse,
             summary="Live events (SSE)", description=sse_doc,
             responses={**_responses(401, 422),
                        200: {"description": "an endless text/event-stream",
                              "content": {"text/event-stream": {"schema": {"type": "string"}}}}})
    async def events(
            last_event_id: Annotated[int | None, Query(ge=0, description="replay after this id")] = None,
            last_event_id_header: Annotated[int | None, Header(alias="Last-Event-ID", ge=0)] = None,
    ) -> EventSourceResponse:
        after = last_event_id_header if last_event_id_header is not None else last_event_id
        first: Event | None = None
        if after is None:
            first = await anyio.to_thread.run_sync(_snapshot_event, service, limiter=sse_limiter)
            after = first.id
        return EventSourceResponse(
            _event_stream(service, after, first, stop_streams, sse_limiter),
            ping=PING_S, send_timeout=SSE_SEND_TIMEOUT_S, cleanup_timeout=2.0)

    base_openapi = app.openapi

    def openapi() -> dict[str, Any]:
        fresh = app.openapi_schema is None
        schema = base_openapi()
        if fresh:  # reads need no token from loopback: declare their auth optional ({})
            for operations in schema["paths"].values():
                get = operations.get("get")
                if get is not None and "security" in get:
                    get["security"] = [{}, *get["security"]]
        return schema

    app.openapi = openapi
    app.mount("/viewer", daemon_viewer(service, token))
    app.add_middleware(_StatusFastPath, service=service)
    return app


class _Server(uvicorn.Server):
    """uvicorn's server that also ends the SSE streams on exit, and whose Ctrl-C/SIGTERM
    make :meth:`run` return instead of re-raising the signal (so the caller can close the
    service)."""

    def __init__(self, config: uvicorn.Config, shutdown: threading.Event) -> None:
        super().__init__(config)
        self.stop_streams = shutdown

    def handle_exit(self, sig: int, frame: FrameType | None) -> None:
        # Not super(): sse-starlette patches it to set a process-wide flag that ends every
        # later stream of the process; our streams watch stop_streams instead.
        self.stop_streams.set()
        if self.should_exit and sig == signal.SIGINT:
            self.force_exit = True  # a second Ctrl-C: stop waiting for connections
        self.should_exit = True

    @contextlib.contextmanager
    def capture_signals(self) -> Generator[None, None, None]:
        if threading.current_thread() is not threading.main_thread():
            yield  # signals belong to the main thread; ServerThread stops via stop()
            return
        originals = {sig: signal.signal(sig, self.handle_exit) for sig in (signal.SIGINT, signal.SIGTERM)}
        try:
            yield
        finally:
            for sig, handler in originals.items():
                signal.signal(sig, handler)


def _bind(host: str, port: int) -> socket.socket:
    """A listening socket, so a busy port is a clear error here (uvicorn would sys.exit).
    Made from getaddrinfo's (family, type, proto): asyncio sets TCP_NODELAY only on
    sockets whose proto is IPPROTO_TCP, and without it every response split in two writes
    waits ~40 ms for a delayed ACK (socket.create_server leaves proto 0)."""
    try:
        family, kind, proto, _, address = socket.getaddrinfo(
            host, port, type=socket.SOCK_STREAM, proto=socket.IPPROTO_TCP, flags=socket.AI_PASSIVE)[0]
        sock = socket.socket(family, kind, proto)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            sock.bind(address)
            sock.listen(128)
        except OSError:
            sock.close()
            raise
    except OSError as exc:
        raise DaemonError(f"cannot listen on {host}:{port}: {exc.strerror or exc}") from exc
    return sock


def _make_server(service: Service, token: str, host: str, port: int) -> _Server:
    shutdown = threading.Event()
    app = create_app(service, token, shutdown=shutdown)
    # No access log and no logging config of our own: no per-request logging cost, and the
    # host program's logging setup stays as it is (uvicorn logs warnings and errors only).
    config = uvicorn.Config(app, host=host, port=port, log_level="warning", access_log=False,
                            log_config=None, lifespan="off", server_header=False,
                            loop="uvloop", http="httptools",
                            timeout_graceful_shutdown=GRACEFUL_SHUTDOWN_S)
    return _Server(config, shutdown)


def _url(host: str, port: int) -> str:
    connect = {"0.0.0.0": "127.0.0.1", "": "127.0.0.1", "::": "::1"}.get(host, host)
    return f"http://[{connect}]:{port}" if ":" in connect else f"http://{connect}:{port}"


class ServerThread:
    """The API served by uvicorn in a background thread (tests, and the daemon when it
    has other work in the main thread). ``port=0`` picks a free port; :attr:`url` is set
    by :meth:`start`. Usable as a context manager."""

    def __init__(self, service: Service, token: str, host: str = DEFAULT_HOST,
                 port: int = DEFAULT_PORT) -> None:
        self.service = service
        self.token = token
        self.host = host
        self.port = port
        self.url: str | None = None
        self._server: _Server | None = None
        self._thread: threading.Thread | None = None

    def start(self, timeout_s: float = 10.0) -> str:
        """Bind, start serving and wait until connections are accepted; returns :attr:`url`."""
        if self._thread is not None:
            raise DaemonError("ServerThread.start: already started")
        sock = _bind(self.host, self.port)
        self.port = sock.getsockname()[1]  # the real port when 0 was asked for
        server = self._server = _make_server(self.service, self.token, self.host, self.port)
        self._thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]},
                                        name=f"lightslab-api-{self.port}", daemon=True)
        self._thread.start()
        deadline = time.monotonic() + timeout_s
        while not server.started:
            if not self._thread.is_alive() or time.monotonic() > deadline:
                self.stop()
                raise DaemonError(f"API server on {self.host}:{self.port} did not start")
            time.sleep(0.01)
        self.url = _url(self.host, self.port)
        return self.url

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop serving (open event streams end within about a second); idempotent."""
        server, thread = self._server, self._thread
        if server is None or thread is None:
            return
        server.stop_streams.set()
        server.should_exit = True
        thread.join(timeout_s)
        if thread.is_alive():
            server.force_exit = True  # skip waiting for connections that will not close
            thread.join(2.0)
        if thread.is_alive():
            _log.warning("API server thread on port %d did not stop", self.port)
        self._server = self._thread = None
        self.url = None

    def __enter__(self) -> ServerThread:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def run_server(service: Service, token: str, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT) -> None:
    """Serve the API in this thread until Ctrl-C or SIGTERM (or an error), then return;
    the caller closes ``service``. Raises :class:`DaemonError` if the port is taken."""
    sock = _bind(host, port)
    _make_server(service, token, host, port).run(sockets=[sock])

"""The daemon's REST layer against a fake Service: token file, auth, error mapping, SSE
(live, replay after reconnect, shutdown with a stream open), schemathesis fuzzing of the
OpenAPI schema, and a 200 req/s load test of GET /status."""

from __future__ import annotations

import os
import signal
import socket
import stat
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
import schemathesis
from _loadgen import run_load
from fastapi.testclient import TestClient
from hypothesis import settings
from schemathesis.checks import positive_data_acceptance

from lightslab.daemon import _auth
from lightslab.daemon._api import ServerThread, create_app, ensure_token, run_server
from lightslab.daemon._events import EventLog
from lightslab.daemon._models import (
    DaemonError,
    DaemonState,
    DeviceHealth,
    Event,
    NotFound,
    RecipeError,
    ScanRecord,
    ScanRequest,
    StateConflict,
    Status,
)

TOKEN = "test-token-0123456789abcdef"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
CONTROL = ["pause", "resume", "abort", "estop", "reset"]
CONTROL_STATE = {"pause": DaemonState.PAUSED, "resume": DaemonState.SCANNING,
                 "abort": DaemonState.ABORTED, "estop": DaemonState.ESTOPPED, "reset": DaemonState.IDLE}


class FakeService:
    """A thread-safe stand-in for DaemonService. ``fail[name]`` is raised by that call."""

    def __init__(self) -> None:
        self.log = EventLog(capacity=1000)
        self._lock = threading.Lock()
        self._status = Status(state=DaemonState.READY, message="fake")
        self._scans: dict[str, ScanRecord] = {}
        self.calls: list[tuple[str, Any]] = []
        self.fail: dict[str, Exception] = {}

    def _enter(self, name: str, arg: Any = None) -> None:
        self.calls.append((name, arg))
        if name in self.fail:
            raise self.fail[name]

    def _become(self, state: DaemonState, cause: str) -> Status:
        source = self._status.state
        self._status = self._status.model_copy(update={"state": state, "updated_at": time.time()})
        self.log.append("transition", {"source": source.value, "target": state.value, "cause": cause})
        return self._status

    def status(self) -> Status:
        with self._lock:
            return self._status

    def list_scans(self) -> list[ScanRecord]:
        with self._lock:
            return list(self._scans.values())

    def get_scan(self, scan_id: str) -> ScanRecord:
        with self._lock:
            self._enter("get_scan", scan_id)
            if scan_id not in self._scans:
                raise NotFound(f"no scan {scan_id!r}")
            return self._scans[scan_id]

    def start_scan(self, request: ScanRequest) -> ScanRecord:
        with self._lock:
            self._enter("start_scan", request)
            if request.recipe_yaml is not None and "bad" in request.recipe_yaml:
                raise RecipeError(f"{request.recipe_path or '<yaml>'}:3:7: grid.nu: must be > 0")
            scan_id = f"s{len(self._scans) + 1}"
            record = ScanRecord(id=scan_id, state=DaemonState.SCANNING, recipe=request.recipe or {},
                                recipe_path=request.recipe_path, recipe_hash="0" * 16,
                                output=request.out or f"/tmp/{scan_id}.zarr", images_total=4)
            self._scans[scan_id] = record
            self._become(DaemonState.SCANNING, "start")
            return record

    def _control(self, name: str, arg: Any = None) -> Status:
        with self._lock:
            self._enter(name, arg)
            return self._become(CONTROL_STATE[name], name)

    def pause(self) -> Status:
        return self._control("pause")

    def resume(self, scan_id: str | None = None) -> Status:
        return self._control("resume", scan_id)

    def abort(self) -> Status:
        return self._control("abort")

    def estop(self) -> Status:
        return self._control("estop")

    def reset(self) -> Status:
        return self._control("reset")

    def events_since(self, last_id: int, timeout_s: float = 0.0) -> list[Event]:
        return self.log.since(last_id, timeout_s)


@pytest.fixture
def service() -> FakeService:
    return FakeService()


@pytest.fixture
def client(service: FakeService) -> Iterator[TestClient]:
    with TestClient(create_app(service, TOKEN)) as c:
        yield c


@pytest.fixture
def remote_client(service: FakeService) -> Iterator[TestClient]:
    with TestClient(create_app(service, TOKEN), client=("10.1.2.3", 5000)) as c:
        yield c


@pytest.fixture
def server(service: FakeService) -> Iterator[ServerThread]:
    thread = ServerThread(service, TOKEN, port=0)
    thread.start()
    yield thread
    thread.stop()


# --- token file ---------------------------------------------------------------------------

def test_token_created_private_and_stable(tmp_path: Path) -> None:
    state_dir = tmp_path / "state" / "lightslab"
    token = ensure_token(state_dir)
    path = state_dir / "token"
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert stat.S_IMODE(state_dir.stat().st_mode) == 0o700
    assert len(token) >= 40 and token.isascii()
    assert ensure_token(state_dir) == token == path.read_text().strip()
    assert ensure_token(tmp_path / "other") != token


def test_token_private_even_with_open_umask(tmp_path: Path) -> None:
    old = os.umask(0)
    try:
        ensure_token(tmp_path)
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "token").stat().st_mode) == 0o600


@pytest.mark.parametrize("mode", [0o644, 0o640, 0o606])
def test_token_with_loose_permissions_refused(tmp_path: Path, mode: int) -> None:
    ensure_token(tmp_path)
    path = tmp_path / "token"
    path.chmod(mode)
    with pytest.raises(DaemonError, match=f"{path}.*mode {mode:04o}"):
        ensure_token(tmp_path)


def test_token_symlink_and_empty_refused(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    real = tmp_path / "real"
    real.write_text("secret")
    real.chmod(0o600)
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "token").symlink_to(real)
    with pytest.raises(DaemonError, match="symbolic link"):
        ensure_token(tmp_path / "a")
    (tmp_path / "b").mkdir()
    empty = tmp_path / "b" / "token"
    empty.touch(mode=0o600)
    monkeypatch.setattr(_auth, "_EMPTY_TOKEN_WAIT_S", 0.1)
    with pytest.raises(DaemonError, match=f"{empty} is empty"):
        ensure_token(tmp_path / "b")


def test_loopback_addresses() -> None:
    for host in ["127.0.0.1", "127.8.9.10", "::1", "::ffff:127.0.0.1", "testclient"]:
        assert _auth.is_loopback(host), host
    for host in [None, "10.1.2.3", "192.168.0.1", "::ffff:10.0.0.1", "2001:db8::1", "example.org", ""]:
        assert not _auth.is_loopback(host), host


def test_empty_token_refused(service: FakeService) -> None:
    with pytest.raises(DaemonError, match="token is empty"):
        create_app(service, "")


# --- auth ---------------------------------------------------------------------------------

@pytest.mark.parametrize("name", CONTROL)
@pytest.mark.parametrize("headers", [
    {}, {"Authorization": "Bearer wrong"}, {"Authorization": f"Basic {TOKEN}"},
    {"Authorization": "Bearer"}, {"Authorization": "Bearer tøken".encode()}, {"Authorization": TOKEN},
], ids=["none", "wrong", "basic", "empty", "non-ascii", "no-scheme"])
def test_control_needs_token(client: TestClient, service: FakeService, name: str,
                             headers: dict[str, str | bytes]) -> None:
    response = client.post(f"/{name}", headers=headers)
    assert response.status_code == 401
    assert response.headers["www-authenticate"] == "Bearer"
    assert isinstance(response.json()["detail"], str)
    assert service.calls == []


@pytest.mark.parametrize("name", CONTROL)
def test_control_with_token(client: TestClient, service: FakeService, name: str) -> None:
    response = client.post(f"/{name}", headers=AUTH)
    assert response.status_code == 200, response.text
    assert Status.model_validate(response.json()).state == CONTROL_STATE[name]
    assert service.calls == [(name, None)]


def test_resume_body(client: TestClient, service: FakeService) -> None:
    assert client.post("/resume", headers=AUTH, json={"scan_id": "s7"}).status_code == 200
    assert client.post("/resume", headers=AUTH, json={}).status_code == 200
    assert client.post("/resume", headers=AUTH, json=None).status_code == 200
    assert service.calls == [("resume", "s7"), ("resume", None), ("resume", None)]
    assert client.post("/resume", headers=AUTH, json={"scan": "s7"}).status_code == 422
    assert client.post("/resume", headers=AUTH, json={"scan_id": 7}).status_code == 422


def test_start_and_read_scans(client: TestClient, service: FakeService) -> None:
    assert client.post("/scans", json={"recipe": {"grid": {}}}).status_code == 401
    response = client.post("/scans", headers=AUTH, json={"recipe": {"grid": {}}, "out": "/data/x.zarr"})
    assert response.status_code == 201, response.text
    record = ScanRecord.model_validate(response.json())
    assert (record.id, record.output, record.recipe) == ("s1", "/data/x.zarr", {"grid": {}})
    assert client.get(f"/scans/{record.id}").json() == response.json()
    assert client.get("/scans").json() == [response.json()]
    assert client.get("/status").json()["state"] == "scanning"


def test_loopback_reads_without_token(client: TestClient) -> None:
    for path in ["/status", "/scans", "/openapi.json", "/docs"]:
        assert client.get(path).status_code == 200, path


@pytest.mark.parametrize("path", ["/status", "/scans", "/scans/s1", "/events"])
def test_remote_reads_need_token(remote_client: TestClient, path: str) -> None:
    for headers in [{}, {"Authorization": "Bearer nope"}]:
        response = remote_client.get(path, headers=headers)
        assert response.status_code == 401, (path, headers)
        assert response.headers["www-authenticate"] == "Bearer"


def test_remote_reads_with_token(remote_client: TestClient, service: FakeService) -> None:
    assert remote_client.get("/status", headers=AUTH).json()["state"] == "ready"
    assert remote_client.get("/scans", headers=AUTH).json() == []
    assert remote_client.get("/scans/nope", headers=AUTH).status_code == 404
    assert remote_client.post("/pause", headers=AUTH).status_code == 200


def test_status_fast_path_matches_the_route(client: TestClient, remote_client: TestClient,
                                            service: FakeService) -> None:
    """Loopback GET /status skips FastAPI; its body must be what the documented route
    (served to a remote client with the token) returns, for a busy status too."""
    service._status = Status(state=DaemonState.SCANNING, scan_id="s1", images_done=17,
                             images_total=256, eta_s=12.5, eta_source="measured",
                             grid_index=(2, 3), orientation=2, orientations=4, step=17,
                             steps=256, message="scanning", updated_at=1.7e9,
                             devices=[DeviceHealth(name="x", backend="grbl", ok=False,
                                                   detail="alarm 9 \u00b5")])
    fast = client.get("/status", params={"ignored": "1"})
    routed = remote_client.get("/status", headers=AUTH)
    assert fast.status_code == routed.status_code == 200
    assert fast.headers["content-type"].startswith("application/json")
    assert fast.json() == routed.json()
    assert Status.model_validate(fast.json()) == service._status
    assert client.post("/status").status_code == 405  # only GET takes the fast path


def test_status_fast_path_bug_is_500(service: FakeService) -> None:
    def broken() -> Status:
        raise RuntimeError("bug in status()")
    service.status = broken  # type: ignore[method-assign]
    with TestClient(create_app(service, TOKEN), raise_server_exceptions=False) as c:
        assert c.get("/status").status_code == 500


# --- errors -------------------------------------------------------------------------------

@pytest.mark.parametrize(("error", "code"), [
    (StateConflict("cannot pause: state is idle"), 409),
    (NotFound("no scan 's9'"), 404),
    (RecipeError("scan.yaml:4:3: grid: unknown field"), 422),
    (DaemonError("camera cam0 is offline"), 400),
])
def test_error_mapping(client: TestClient, service: FakeService, error: Exception, code: int) -> None:
    service.fail["pause"] = error
    response = client.post("/pause", headers=AUTH)
    assert response.status_code == code
    assert response.json() == {"detail": str(error)}


def test_scan_errors(client: TestClient, service: FakeService) -> None:
    assert client.get("/scans/s404").status_code == 404
    response = client.post("/scans", headers=AUTH,
                           json={"recipe_yaml": "bad: 1\n", "recipe_path": "lab/scan.yaml"})
    assert response.status_code == 422
    assert response.json() == {"detail": "lab/scan.yaml:3:7: grid.nu: must be > 0"}
    service.fail["start_scan"] = StateConflict("a scan is already running")
    assert client.post("/scans", headers=AUTH, json={"recipe_path": "a.yaml"}).status_code == 409


@pytest.mark.parametrize("body", [
    b"{not json", b"[]", b'"recipe"', b'{"recipe": 5}', b'{"recipe": {}, "colour": 1}',
    b"{}", b'{"recipe": {}, "recipe_yaml": "a: 1"}', b'{"recipe": {}, "recipe_path": "a.yaml"}',
], ids=["malformed", "list", "string", "wrong-type", "extra-field", "no-source", "two-sources",
        "recipe-and-path"])
def test_bad_scan_body_is_422(client: TestClient, service: FakeService, body: bytes) -> None:
    response = client.post("/scans", headers={**AUTH, "Content-Type": "application/json"}, content=body)
    assert response.status_code == 422, response.text
    assert "detail" in response.json()
    assert all(name != "start_scan" for name, _ in service.calls)


def test_oversized_body_is_413(client: TestClient, service: FakeService) -> None:
    body = b'{"recipe_yaml": "' + b"x" * (2 << 20) + b'"}'
    response = client.post("/scans", headers={**AUTH, "Content-Type": "application/json"}, content=body)
    assert response.status_code == 413
    assert service.calls == []


def test_bad_event_id_is_422(client: TestClient) -> None:
    assert client.get("/events?last_event_id=abc").status_code == 422
    assert client.get("/events", headers={"Last-Event-ID": "-1"}).status_code == 422


def test_openapi_schema(client: TestClient) -> None:
    schema = client.get("/openapi.json").json()
    paths = schema["paths"]
    assert set(paths) == {"/status", "/events", "/scans", "/scans/{scan_id}", "/pause", "/resume",
                          "/abort", "/estop", "/reset"}
    assert schema["components"]["securitySchemes"]["HTTPBearer"]["scheme"] == "bearer"
    ok = paths["/status"]["get"]["responses"]["200"]["content"]["application/json"]["schema"]
    assert ok == {"$ref": "#/components/schemas/Status"}
    assert "201" in paths["/scans"]["post"]["responses"]
    assert "text/event-stream" in paths["/events"]["get"]["responses"]["200"]["content"]


# --- SSE ----------------------------------------------------------------------------------

class SSEReader:
    """Reads events off one SSE response (comments and pings skipped)."""

    def __init__(self, response: httpx.Response) -> None:
        self.lines = response.iter_lines()

    def read(self, count: int) -> list[dict[str, str]]:
        """The next ``count`` events as their fields."""
        events: list[dict[str, str]] = []
        fields: dict[str, str] = {}
        for line in self.lines:
            if not line:
                if fields:
                    events.append(fields)
                    fields = {}
                    if len(events) == count:
                        return events
                continue
            if line.startswith(":"):
                continue
            key, _, value = line.partition(":")
            fields[key] = value.removeprefix(" ")
        raise AssertionError(f"stream ended after {len(events)} of {count} events")


def as_event(fields: dict[str, str]) -> Event:
    event = Event.model_validate_json(fields["data"])
    assert (fields["id"], fields["event"]) == (str(event.id), event.kind)
    return event


def test_sse_live_then_replay_after_reconnect(server: ServerThread, service: FakeService) -> None:
    service.log.append("log", {"message": "before", "level": "info"})
    url = f"{server.url}/events"
    with httpx.Client(timeout=5.0) as http:
        with http.stream("GET", url) as response:
            assert response.status_code == 200
            assert response.headers["content-type"].startswith("text/event-stream")
            sse = SSEReader(response)
            first = as_event(sse.read(1)[0])
            # Start from now: one progress event with the status, numbered as the newest event.
            assert (first.kind, first.id, first.data["state"]) == ("progress", 1, "ready")
            service.log.append("log", {"message": "live 1", "level": "info"})
            service.log.append("log", {"message": "live 2", "level": "info"})
            live = [as_event(f) for f in sse.read(2)]
            assert [e.data["message"] for e in live] == ["live 1", "live 2"]
            assert [e.id for e in live] == [2, 3]
        # Disconnected: these are missed, then replayed from Last-Event-ID.
        missed = [service.log.append("log", {"message": f"missed {k}", "level": "info"}) for k in range(3)]
        with http.stream("GET", url, headers={"Last-Event-ID": str(live[-1].id)}) as response:
            sse = SSEReader(response)
            assert [as_event(f) for f in sse.read(3)] == missed
            marker = service.log.append("log", {"message": "after", "level": "info"})
            assert as_event(sse.read(1)[0]) == marker  # nothing extra in between
        with http.stream("GET", url, params={"last_event_id": missed[0].id}) as response:
            assert [as_event(f) for f in SSEReader(response).read(3)] == [*missed[1:], marker]


def test_stop_with_open_stream(service: FakeService) -> None:
    server = ServerThread(service, TOKEN, port=0)
    url = server.start()
    outcome: dict[str, Any] = {}
    connected = threading.Event()

    def reader() -> None:
        try:
            with httpx.stream("GET", f"{url}/events", timeout=10.0) as response:
                sse = SSEReader(response)
                outcome["first"] = sse.read(1)
                connected.set()
                outcome["rest"] = list(sse.lines)  # ends when the server stops
            outcome["clean"] = True
        except httpx.HTTPError as exc:
            outcome["error"] = exc
        finally:
            connected.set()

    thread = threading.Thread(target=reader, daemon=True)
    thread.start()
    assert connected.wait(5.0) and "first" in outcome, outcome
    started = time.monotonic()
    server.stop()
    stop_s = time.monotonic() - started
    thread.join(5.0)
    assert stop_s < 3.0, f"stop() took {stop_s:.2f} s with a stream open"
    assert not thread.is_alive()
    assert outcome.get("clean"), outcome
    with pytest.raises(httpx.ConnectError):
        httpx.get(f"{url}/status", timeout=1.0)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_run_server_returns_on_signal(service: FakeService, sig: signal.Signals) -> None:
    probe = socket.create_server(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    url = f"http://127.0.0.1:{port}"
    outcome: dict[str, Any] = {}

    def client() -> None:
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            try:
                httpx.get(f"{url}/status", timeout=1.0)
                break
            except httpx.ConnectError:
                time.sleep(0.05)
        try:
            with httpx.stream("GET", f"{url}/events", timeout=10.0) as response:
                sse = SSEReader(response)
                sse.read(1)
                outcome["signalled_at"] = time.monotonic()
                os.kill(os.getpid(), sig)  # handled in the main thread, inside run_server
                outcome["rest"] = list(sse.lines)
            outcome["clean"] = True
        except httpx.HTTPError as exc:
            outcome["error"] = exc

    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    thread = threading.Thread(target=client, daemon=True)
    watchdog = threading.Timer(20.0, os.kill, (os.getpid(), signal.SIGINT))  # never hang the run
    thread.start()
    watchdog.start()
    try:
        run_server(service, TOKEN, "127.0.0.1", port)  # returns, does not re-raise the signal
    finally:
        watchdog.cancel()
    returned_s = time.monotonic() - outcome["signalled_at"]
    thread.join(5.0)
    assert returned_s < 3.0, f"run_server took {returned_s:.2f} s to return"
    assert outcome.get("clean"), outcome
    assert {s: signal.getsignal(s) for s in before} == before


def test_server_thread_port_in_use(server: ServerThread, service: FakeService) -> None:
    with pytest.raises(DaemonError, match=f"cannot listen on 127.0.0.1:{server.port}"):
        ServerThread(service, TOKEN, port=server.port).start()
    assert httpx.get(f"{server.url}/status").json()["state"] == "ready"


def test_sequential_requests_are_not_delayed(server: ServerThread) -> None:
    # Without TCP_NODELAY on accepted sockets each response waits ~40 ms for a delayed ACK.
    with httpx.Client(timeout=5.0) as http:
        http.get(f"{server.url}/status")
        times_ms = []
        for _ in range(30):
            started = time.perf_counter()
            assert http.get(f"{server.url}/status").status_code == 200
            times_ms.append((time.perf_counter() - started) * 1e3)
    assert sorted(times_ms)[len(times_ms) // 2] < 20, times_ms


# --- schemathesis -------------------------------------------------------------------------

_fuzz_service = FakeService()
schema = schemathesis.openapi.from_asgi("/openapi.json", create_app(_fuzz_service, TOKEN)).exclude(
    path="/events")  # endless stream; its parameters are checked in test_bad_event_id_is_422


@schema.parametrize()
@settings(max_examples=20, deadline=None)
def test_schemathesis(case: schemathesis.Case) -> None:
    # POST /scans: a schema-valid body can still be a bad recipe (422 naming file:line:column),
    # and "exactly one recipe source" is not expressed in the ScanRequest schema.
    excluded = [positive_data_acceptance] if case.operation.label == "POST /scans" else []
    response = case.call_and_validate(headers=AUTH, excluded_checks=excluded)
    assert response.status_code < 500
    # The coverage phase also drops or mangles the Authorization header on purpose.
    if response.request.headers.get("Authorization") == AUTH["Authorization"]:
        assert response.status_code != 401


# --- load ---------------------------------------------------------------------------------

def test_loadgen_refuses_remote_urls() -> None:
    with pytest.raises(ValueError, match="only loads this machine"):
        run_load("http://10.0.0.1:8740", 10, 1)
    with pytest.raises(ValueError, match="out of bounds"):
        run_load("http://127.0.0.1:8740", 1e9, 3600)


def test_loadgen_counts_errors_and_latency(server: ServerThread) -> None:
    assert server.url is not None
    result = run_load(server.url, rate_hz=50, duration_s=0.4, path="/scans/missing")
    assert (result.sent, result.errors, result.latencies_ms) == (20, 20, [])
    assert result.error_samples[0] == "HTTP 404"
    result = run_load(server.url, rate_hz=50, duration_s=0.4)
    assert (result.sent, result.errors, len(result.latencies_ms)) == (20, 0, 20)
    assert 0 < result.p50_ms <= result.p99_ms <= result.max_ms


@pytest.mark.slow
def test_status_under_load(server: ServerThread, service: FakeService) -> None:
    assert server.url is not None
    # An SSE client stays connected throughout: open streams must not slow /status.
    with httpx.Client(timeout=60.0) as http, http.stream("GET", f"{server.url}/events") as stream:
        SSEReader(stream).read(1)
        # isolate: the generator in its own process, as a real client, not on our GIL.
        result = run_load(server.url, rate_hz=200, duration_s=30, isolate=True)
    print(result.summary())
    assert result.sent == 6000
    assert result.errors == 0, result.summary()
    assert len(result.latencies_ms) == 6000
    assert result.p99_ms < 50, result.summary()
    assert result.achieved_hz > 190, result.summary()

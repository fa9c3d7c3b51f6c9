"""The daemon's CLI clients against the real REST app (``ServerThread``) serving a fake,
thread-safe service; ``lightslab daemon`` with a fake ``DaemonService``."""

from __future__ import annotations

import json
import os
import signal
import socket
import stat
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any, ClassVar

import pytest
from typer.testing import CliRunner

from lightslab.cli import _daemon as cli_daemon
from lightslab.cli import app
from lightslab.daemon._events import EventLog
from lightslab.daemon._models import (
    DaemonState,
    DeviceHealth,
    NotFound,
    ScanRecord,
    ScanRequest,
    StateConflict,
    Status,
)

SCAN_ID = "20261218-071500-demo"
TOKEN = "test-token-0123456789"
runner = CliRunner()


class FakeService:
    """The ``Service`` protocol over a lock and an :class:`EventLog`; ``calls`` records what
    the REST layer asked for."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.events = EventLog()
        self.calls: list[tuple[str, Any]] = []
        self.event_reads = 0  # calls of events_since: an SSE client is connected
        self._scans: dict[str, ScanRecord] = {}
        self._status = Status(
            state=DaemonState.READY, updated_at=time.time(),
            devices=[DeviceHealth(name="pan", backend="dynamixel", ok=True),
                     DeviceHealth(name="camera", backend="opencv", ok=False,
                                  detail="no frames for 2 s")])

    def _update(self, cause: str, **changes: Any) -> Status:
        with self._lock:
            old = self._status
            new = old.model_copy(update={**changes, "updated_at": time.time()})
            self._status = new
            if new.scan_id in self._scans:
                self._scans[new.scan_id] = self._scans[new.scan_id].model_copy(
                    update={"state": new.state, "images_done": new.images_done})
        if new.state != old.state:
            self.events.append("transition", {"source": str(old.state),
                                              "target": str(new.state), "cause": cause})
        self.events.append("progress", new.model_dump(mode="json"))
        return new

    def _call(self, name: str, arg: Any = None) -> None:
        with self._lock:
            self.calls.append((name, arg))

    # -- the Service protocol --
    def status(self) -> Status:
        with self._lock:
            return self._status

    def list_scans(self) -> list[ScanRecord]:
        with self._lock:
            return list(self._scans.values())

    def get_scan(self, scan_id: str) -> ScanRecord:
        with self._lock:
            if scan_id not in self._scans:
                raise NotFound(f"no scan {scan_id}")
            return self._scans[scan_id]

    def start_scan(self, request: ScanRequest) -> ScanRecord:
        self._call("start_scan", request)
        record = ScanRecord(id=SCAN_ID, state=DaemonState.SCANNING, recipe={"name": "demo"},
                            recipe_path=request.recipe_path, recipe_hash="ab12cd34",
                            output=request.out or "/data/scans/demo.lfz", images_total=8,
                            started_at=time.time())
        with self._lock:
            self._scans[record.id] = record
        self._update("scan", state=DaemonState.SCANNING, scan_id=SCAN_ID, images_done=0,
                     images_total=8, orientation=1, orientations=2, grid_index=(0, 0),
                     step=0, steps=8, eta_s=8.0, eta_source="plan")
        return record

    def pause(self) -> Status:
        self._call("pause")
        if self.status().state != DaemonState.SCANNING:
            raise StateConflict(f"cannot pause: the daemon is {self.status().state}")
        return self._update("pause", state=DaemonState.PAUSED)

    def resume(self, scan_id: str | None = None) -> Status:
        self._call("resume", scan_id)
        return self._update("resume", state=DaemonState.SCANNING)

    def abort(self) -> Status:
        self._call("abort")
        return self._update("abort", state=DaemonState.ABORTED)

    def estop(self) -> Status:
        self._call("estop")
        return self._update("estop", state=DaemonState.ESTOPPED, last_error="emergency stop")

    def reset(self) -> Status:
        self._call("reset")
        return self._update("reset", state=DaemonState.READY, last_error=None)

    def events_since(self, last_id: int, timeout_s: float = 0.0) -> list[Any]:
        with self._lock:
            self.event_reads += 1
        return self.events.since(last_id, timeout_s)

    # -- test helpers --
    def advance(self, images: int) -> Status:
        st = self.status()
        done = min(st.images_total, st.images_done + images)
        k = 1 + done * st.orientations // (st.images_total + 1)
        return self._update("progress", images_done=done, step=done, orientation=k,
                            grid_index=(done % 4 // 2, done % 2), eta_s=8.0 - done,
                            eta_source="measured")

    def finish(self) -> Status:
        return self._update("complete", state=DaemonState.DONE, eta_s=0.0)


@pytest.fixture(autouse=True)
def _clean_env(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    for name in ("LIGHTSLAB_URL", "LIGHTSLAB_STATE_DIR"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "xdg-state"))


@pytest.fixture
def state_dir(tmp_path: Path) -> Path:
    d = tmp_path / "state"
    d.mkdir()
    (d / "token").write_text(TOKEN + "\n")
    (d / "token").chmod(0o600)
    return d


@pytest.fixture
def daemon(state_dir: Path) -> Iterator[tuple[FakeService, str]]:
    from lightslab.daemon._api import ServerThread

    service = FakeService()
    server = ServerThread(service, TOKEN, port=0)
    server.start()
    try:
        yield service, str(server.url)
    finally:
        server.stop()


def cli(url: str, state_dir: Path, *args: str) -> Any:
    return runner.invoke(app, [*args, "--url", url, "--state-dir", str(state_dir)])


def one_error_line(result: Any) -> str:
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, result.output
    return lines[0]


def closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# -- scan ----------------------------------------------------------------------------------
def test_scan_posts_absolute_paths_and_ends_with_the_id(
        daemon: tuple[FakeService, str], state_dir: Path, tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch) -> None:
    service, url = daemon
    (tmp_path / "demo.yaml").write_text("name: demo\n")
    monkeypatch.chdir(tmp_path)
    r = cli(url, state_dir, "scan", "demo.yaml", "--out", "scans/demo.lfz")
    assert r.exit_code == 0, r.output
    assert r.stdout.strip().splitlines()[-1].endswith(SCAN_ID)
    ((name, request),) = service.calls
    assert name == "start_scan"
    assert request.recipe_path == str(tmp_path / "demo.yaml")
    assert request.out == str(tmp_path / "scans" / "demo.lfz")
    assert str(tmp_path / "scans" / "demo.lfz") in r.stdout


def test_scan_of_a_missing_recipe_fails_before_the_daemon(
        daemon: tuple[FakeService, str], state_dir: Path, tmp_path: Path) -> None:
    service, url = daemon
    r = cli(url, state_dir, "scan", str(tmp_path / "nope.yaml"))
    assert r.exit_code == 2
    assert "nope.yaml" in one_error_line(r)
    assert service.calls == []


def test_scan_dry_run_needs_no_daemon(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    import lightslab.daemon as daemon_pkg

    seen: list[tuple[Path, Path | None, Path | None]] = []

    def fake_report(recipe_path: Path, rig_path: Path | None = None,
                    out: Path | None = None) -> list[str]:
        seen.append((recipe_path, rig_path, out))
        return ["8 images in 2 orientations", "estimated duration 0:01:20"]

    monkeypatch.setattr(daemon_pkg, "dry_run_report", fake_report, raising=False)
    r = runner.invoke(app, ["scan", "r.yaml", "--dry-run", "--out", "o.lfz",
                            "--url", f"http://127.0.0.1:{closed_port()}"])
    assert r.exit_code == 0, r.output
    assert r.stdout.splitlines() == ["8 images in 2 orientations", "estimated duration 0:01:20"]
    assert seen == [(Path("r.yaml"), daemon_pkg.DEFAULT_SIM_RIG, Path("o.lfz"))]
    r = runner.invoke(app, ["scan", "r.yaml", "--dry-run", "--rig", "lab.yaml"])
    assert r.exit_code == 0, r.output
    assert seen[-1][1] == Path("lab.yaml")


# -- status --------------------------------------------------------------------------------
def test_status_text_and_json(daemon: tuple[FakeService, str], state_dir: Path) -> None:
    service, url = daemon
    service.start_scan(ScanRequest(recipe_path="/r/demo.yaml"))
    service.advance(3)
    r = cli(url, state_dir, "status")
    assert r.exit_code == 0, r.output
    for text in ("scanning", SCAN_ID, "3/8", "1 of 2", "(measured)", "FAULT", "no frames"):
        assert text in r.stdout, text
    r = cli(url, state_dir, "status", "--json")
    assert r.exit_code == 0, r.output
    data = json.loads(r.stdout)
    assert data["state"] == "scanning" and data["images_done"] == 3
    assert data["scan_id"] == SCAN_ID


def test_env_vars_pick_url_and_state_dir(daemon: tuple[FakeService, str], state_dir: Path
                                         ) -> None:
    service, url = daemon
    env = {"LIGHTSLAB_URL": url, "LIGHTSLAB_STATE_DIR": str(state_dir)}
    r = runner.invoke(app, ["status", "--json"], env=env)
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["state"] == "ready"
    service.start_scan(ScanRequest(recipe_path="/r/demo.yaml"))
    r = runner.invoke(app, ["pause"], env=env)  # a POST: the token came from the env's dir
    assert r.exit_code == 0, r.output
    assert service.calls[-1] == ("pause", None)


def test_default_state_dir_follows_xdg(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    assert cli_daemon.default_state_dir() == tmp_path / "xdg-state" / "lightslab"
    monkeypatch.delenv("XDG_STATE_HOME")
    assert cli_daemon.default_state_dir() == Path.home() / ".local" / "state" / "lightslab"


# -- control -------------------------------------------------------------------------------
def test_control_commands_reach_the_service(daemon: tuple[FakeService, str], state_dir: Path
                                            ) -> None:
    service, url = daemon
    service.start_scan(ScanRequest(recipe_path="/r/demo.yaml"))
    expected = [(["pause"], ("pause", None), "paused"),
                (["resume"], ("resume", None), "scanning"),
                (["resume", SCAN_ID], ("resume", SCAN_ID), "scanning"),
                (["abort"], ("abort", None), "aborted"),
                (["estop"], ("estop", None), "estopped"),
                (["reset"], ("reset", None), "ready")]
    for args, call, state in expected:
        r = cli(url, state_dir, *args)
        assert r.exit_code == 0, r.output
        assert service.calls[-1] == call
        lines = r.stdout.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith(state), r.stdout


def test_conflict_prints_the_detail_in_one_line(daemon: tuple[FakeService, str],
                                                state_dir: Path) -> None:
    _, url = daemon
    r = cli(url, state_dir, "pause")  # nothing to pause
    assert r.exit_code == 1
    line = one_error_line(r)
    assert "cannot pause" in line and "409" in line


def test_wrong_token_is_one_line(daemon: tuple[FakeService, str], tmp_path: Path) -> None:
    service, url = daemon
    wrong = tmp_path / "wrong"
    wrong.mkdir()
    (wrong / "token").write_text("not-the-token\n")
    r = cli(url, wrong, "abort")
    assert r.exit_code == 1
    assert "401" in one_error_line(r) and str(wrong / "token") in r.stderr
    assert service.calls == []


def test_missing_token_says_where_it_looked(daemon: tuple[FakeService, str], tmp_path: Path
                                            ) -> None:
    _, url = daemon
    r = cli(url, tmp_path / "empty", "estop")
    assert r.exit_code == 1
    assert str(tmp_path / "empty" / "token") in one_error_line(r)


def test_unreachable_daemon_is_one_line(state_dir: Path) -> None:
    url = f"http://127.0.0.1:{closed_port()}"
    for args in (["status"], ["pause"], ["scans"], ["status", "--watch"]):
        r = cli(url, state_dir, *args)
        assert r.exit_code == 1, r.output
        line = one_error_line(r)
        assert f"no daemon at {url}" in line and "lightslab daemon --rig" in line


def test_hung_daemon_times_out(state_dir: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(cli_daemon, "TIMEOUT_S", 0.3)
    with socket.create_server(("127.0.0.1", 0)) as server:  # accepts, never answers
        url = f"http://127.0.0.1:{server.getsockname()[1]}"
        t0 = time.monotonic()
        r = cli(url, state_dir, "status")
    assert time.monotonic() - t0 < 5
    assert r.exit_code == 1
    assert "did not answer" in one_error_line(r)


# -- scans ---------------------------------------------------------------------------------
def test_scans_history(daemon: tuple[FakeService, str], state_dir: Path) -> None:
    service, url = daemon
    service.start_scan(ScanRequest(recipe_path="/r/demo.yaml", out="/data/x.lfz"))
    service.advance(2)
    r = cli(url, state_dir, "scans", "--json")
    assert r.exit_code == 0, r.output
    (rec,) = json.loads(r.stdout)
    assert rec["id"] == SCAN_ID and rec["output"] == "/data/x.lfz" and rec["images_done"] == 2
    r = cli(url, state_dir, "scans")
    assert r.exit_code == 0, r.output
    assert "2/8" in r.stdout and "scanning" in r.stdout


# -- status --watch ------------------------------------------------------------------------
def _watch_process(url: str, state_dir: Path) -> subprocess.Popen[str]:
    env = {**os.environ, "LIGHTSLAB_URL": url, "LIGHTSLAB_STATE_DIR": str(state_dir)}
    code = "from lightslab.cli import main; main()"
    return subprocess.Popen([sys.executable, "-c", code, "status", "--watch"], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def wait_for_sse_client(service: FakeService, proc: subprocess.Popen[str]) -> None:
    deadline = time.monotonic() + 30
    while service.event_reads == 0:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "the watcher never opened /events"
        time.sleep(0.05)
    time.sleep(0.2)


def test_watch_follows_events_until_done(daemon: tuple[FakeService, str], state_dir: Path
                                         ) -> None:
    service, url = daemon
    service.start_scan(ScanRequest(recipe_path="/r/demo.yaml"))
    proc = _watch_process(url, state_dir)
    try:
        wait_for_sse_client(service, proc)
        for _ in range(4):
            service.advance(2)
            time.sleep(0.1)
        time.sleep(0.3)
        assert proc.poll() is None, proc.communicate()  # 8/8 images, but not done yet
        t_done = time.monotonic()
        service.finish()
        out, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert time.monotonic() - t_done < 5  # it followed the event, not a slow re-poll
    assert proc.returncode == 0, err
    last = out.strip().splitlines()[-1]
    assert last.startswith("done") and SCAN_ID in last and "8/8" in last


def test_watch_polls_without_an_event_stream(daemon: tuple[FakeService, str], state_dir: Path,
                                             monkeypatch: pytest.MonkeyPatch) -> None:
    service, url = daemon
    service.start_scan(ScanRequest(recipe_path="/r/demo.yaml"))

    def no_events(self: Any, last_id: int | None) -> Iterator[Any]:
        raise cli_daemon.NoEventStreamError
        yield

    monkeypatch.setattr(cli_daemon.DaemonClient, "events", no_events)
    monkeypatch.setattr(cli_daemon, "POLL_S", 0.05)
    threading.Timer(0.5, lambda: (service.advance(8), service.abort())).start()
    r = cli(url, state_dir, "status", "--watch")
    assert r.exit_code == 1  # aborted: the scan did not finish
    assert r.stdout.strip().splitlines()[-1].startswith("aborted")


def test_watch_ends_on_ctrl_c(daemon: tuple[FakeService, str], state_dir: Path) -> None:
    service, url = daemon
    service.start_scan(ScanRequest(recipe_path="/r/demo.yaml"))
    proc = _watch_process(url, state_dir)
    try:
        wait_for_sse_client(service, proc)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=10)
    finally:
        proc.kill()
    assert proc.returncode == 130 and "Traceback" not in err


def test_events_replay_after_last_event_id(daemon: tuple[FakeService, str], state_dir: Path
                                           ) -> None:
    service, url = daemon
    for i in range(3):
        service.events.append("log", {"message": f"m{i}", "level": "info"})
    got = []
    for ev_id, kind, event in cli_daemon.DaemonClient(url, state_dir).events(1):
        got.append((ev_id, kind, event["data"]["message"]))
        if len(got) == 2:
            break
    assert got == [(2, "log", "m1"), (3, "log", "m2")]


def test_watch_reconnects_with_the_last_event_id(daemon: tuple[FakeService, str],
                                                 state_dir: Path,
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    service, url = daemon
    service.start_scan(ScanRequest(recipe_path="/r/demo.yaml"))
    asked: list[int | None] = []

    def dropping_stream(self: Any, last_id: int | None) -> Iterator[Any]:
        asked.append(last_id)  # each stream gives one event, then the connection drops
        if len(asked) == 3:
            service.finish()
        yield 40 + len(asked), "progress", {"data": service.status().model_dump(mode="json")}

    monkeypatch.setattr(cli_daemon.DaemonClient, "events", dropping_stream)
    r = cli(url, state_dir, "status", "--watch")
    assert r.exit_code == 0, r.output
    assert asked == [None, 41, 42]
    assert r.stdout.strip().splitlines()[-1].startswith("done")


def test_watch_of_an_idle_daemon_ends_at_once(daemon: tuple[FakeService, str],
                                              state_dir: Path) -> None:
    _, url = daemon
    r = cli(url, state_dir, "status", "--watch")
    assert r.exit_code == 0, r.output
    assert r.stdout.strip() == "ready"


# -- daemon --------------------------------------------------------------------------------
class FakeDaemonService:
    instances: ClassVar[list[FakeDaemonService]] = []

    def __init__(self, rig_path: Path, state_dir: Path, **kwargs: Any) -> None:
        self.args = (rig_path, state_dir, kwargs)
        self.started = self.closed = False
        FakeDaemonService.instances.append(self)

    def start(self) -> None:
        if self.args[0].name == "broken.yaml":
            raise OSError(f"{self.args[0]}: joint pan: no answer on /dev/ttyUSB0")
        self.started = True

    def close(self) -> None:
        self.closed = True


def test_daemon_serves_then_closes_on_ctrl_c(monkeypatch: pytest.MonkeyPatch,
                                             tmp_path: Path) -> None:
    import lightslab.daemon as daemon_pkg

    served: list[tuple[Any, str, str, int]] = []

    def fake_run_server(service: Any, token: str, host: str, port: int) -> None:
        served.append((service, token, host, port))
        raise KeyboardInterrupt

    FakeDaemonService.instances.clear()
    monkeypatch.setattr(daemon_pkg, "DaemonService", FakeDaemonService, raising=False)
    monkeypatch.setattr(daemon_pkg, "run_server", fake_run_server)
    state, port = tmp_path / "st", closed_port()
    sigterm_before = signal.getsignal(signal.SIGTERM)
    r = runner.invoke(app, ["daemon", "--rig", "sim.yaml", "--state-dir", str(state),
                            "--port", str(port), "--time-scale", "20", "--no-resume",
                            "--gantry", "g.json"])
    assert r.exit_code == 0, r.output
    (svc,) = FakeDaemonService.instances
    assert svc.started and svc.closed
    assert svc.args == (Path("sim.yaml"), state,
                        {"time_scale": 20.0, "resume": False, "gantry_path": Path("g.json"),
                         "intrinsics_path": None})
    ((service, token, host, port_served),) = served
    assert service is svc and (host, port_served) == ("127.0.0.1", port)
    token_file = state / "token"
    assert token_file.read_text().strip() == token
    assert stat.S_IMODE(token_file.stat().st_mode) == 0o600
    assert f"http://127.0.0.1:{port}" in r.stdout and str(token_file) in r.stdout
    assert signal.getsignal(signal.SIGTERM) == sigterm_before  # restored after close


def test_daemon_start_failure_is_one_line_and_closes(monkeypatch: pytest.MonkeyPatch,
                                                     tmp_path: Path) -> None:
    import lightslab.daemon as daemon_pkg

    FakeDaemonService.instances.clear()
    monkeypatch.setattr(daemon_pkg, "DaemonService", FakeDaemonService, raising=False)
    r = runner.invoke(app, ["daemon", "--rig", "broken.yaml", "--state-dir", str(tmp_path),
                            "--port", str(closed_port())])
    assert r.exit_code == 2
    assert "no answer on /dev/ttyUSB0" in one_error_line(r)
    assert FakeDaemonService.instances[0].closed


def test_daemon_on_a_busy_port_fails_before_opening_the_rig(monkeypatch: pytest.MonkeyPatch,
                                                           tmp_path: Path) -> None:
    import lightslab.daemon as daemon_pkg

    FakeDaemonService.instances.clear()
    monkeypatch.setattr(daemon_pkg, "DaemonService", FakeDaemonService, raising=False)
    with socket.create_server(("127.0.0.1", 0)) as busy:
        r = runner.invoke(app, ["daemon", "--rig", "sim.yaml", "--state-dir", str(tmp_path),
                                "--port", str(busy.getsockname()[1])])
    assert r.exit_code == 2
    assert "cannot listen" in one_error_line(r)
    assert FakeDaemonService.instances == []  # nothing homed


# -- recipe schema -------------------------------------------------------------------------
def test_recipe_schema_is_json(tmp_path: Path) -> None:
    r = runner.invoke(app, ["recipe", "schema"])
    assert r.exit_code == 0, r.output
    schema = json.loads(r.stdout)
    assert schema.get("type") == "object" and "properties" in schema
    out = tmp_path / "recipe.schema.json"
    r = runner.invoke(app, ["recipe", "schema", "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert json.loads(out.read_text()) == schema

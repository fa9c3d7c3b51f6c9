"""``kill -9`` of the real daemon (``lightslab daemon`` in a subprocess, on the sim rig
through the wire-protocol twins) at seeded random points of a scan, each followed by a
restart that resumes it (resume on start is the default): nothing lost, nothing captured
twice, and the final store byte-identical (per-image sha256 checksums) to that of an
uninterrupted scan of the same recipe.

The kills come one after another in the same scan (kill, restart, scan on, kill again,
...), so every restart also resumes a scan that was itself resumed. Each kill point is an
``images_done`` drawn from a seeded RNG (one in the first orientation, one in the middle,
one in the last orientation) plus a random delay of up to about one step, so the kill lands
at a random phase of a step (moving, capturing, reprojecting, writing, committing).
"""

from __future__ import annotations

import json
import os
import random
import signal
import socket
import sqlite3
import subprocess
import time
from pathlib import Path
from typing import Any

import httpx
import pytest

from lightslab.daemon import DaemonService, DaemonState, ScanRequest
from lightslab.lightfield import LightFieldStore, open_lightfield

REPO = Path(__file__).resolve().parents[1]
RIG = REPO / "configs" / "rigs" / "sim.yaml"
SCENE = REPO / "configs" / "scenes" / "default.yaml"
LIGHTSLAB = REPO / ".venv" / "bin" / "lightslab"
TIME_SCALE = 30.0
N_ORIENT, NU, NV = 4, 2, 2
PER_ORIENT = NU * NV
N_IMAGES = N_ORIENT * PER_ORIENT
RECIPE = f"""\
name: crash
uv_samples: [{NU}, {NV}]
st_samples: [32, 32]
turntable_deg: [0, 90, 180, 270]
slab: {{uv_x_mm: [-250, 250], uv_y_mm: [-125, 125], st_size_mm: [250, 250]}}
scene: {SCENE}
"""
SEED = 14
START_TIMEOUT_S = 90.0  # a daemon start imports the stack and opens the twins (shared CPUs)
SCAN_TIMEOUT_S = 120.0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Daemon:
    """``lightslab daemon`` as a subprocess on one state dir and port."""

    def __init__(self, state_dir: Path, port: int, log: Path) -> None:
        self.state_dir, self.port, self.log = state_dir, port, log
        self.url = f"http://127.0.0.1:{port}"
        self.proc: subprocess.Popen[bytes] | None = None
        self.starts = 0
        self.up_s: list[float] = []  # wall seconds from launch to the first answer
        self._t_launch = 0.0

    def launch(self) -> None:
        assert self.proc is None
        env = {**os.environ, "MUJOCO_GL": "egl", "PYOPENGL_PLATFORM": "egl"}
        with open(self.log, "ab") as log:
            self.proc = subprocess.Popen(
                [str(LIGHTSLAB), "daemon", "--rig", str(RIG), "--state-dir", str(self.state_dir),
                 "--port", str(self.port), "--time-scale", f"{TIME_SCALE:g}"],
                stdout=log, stderr=subprocess.STDOUT, env=env, cwd=REPO)
        self.starts += 1
        self._t_launch = time.monotonic()

    def start(self) -> dict[str, Any]:
        """Start (unless launched) and wait until the API answers (the daemon has homed
        and, with an interrupted scan in the journal, resumed it); the first status."""
        if self.proc is None:
            self.launch()
        assert self.proc is not None
        t0 = time.monotonic()
        while True:
            if self.proc.poll() is not None:
                raise AssertionError(f"the daemon exited with {self.proc.returncode}:\n"
                                     f"{self.log.read_text()[-3000:]}")
            try:
                st = self.status()
                self.up_s.append(time.monotonic() - self._t_launch)
                return st
            except httpx.HTTPError:
                pass
            if time.monotonic() - t0 > START_TIMEOUT_S:
                raise AssertionError(f"the daemon did not answer in {START_TIMEOUT_S:g} s:\n"
                                     f"{self.log.read_text()[-3000:]}")
            time.sleep(0.05)

    def status(self) -> dict[str, Any]:
        r = httpx.get(f"{self.url}/status", timeout=5.0)  # loopback: no token needed
        r.raise_for_status()
        return r.json()

    def post(self, path: str, body: dict[str, Any]) -> httpx.Response:
        token = (self.state_dir / "token").read_text().strip()
        return httpx.post(f"{self.url}{path}", json=body, timeout=30.0,
                          headers={"Authorization": f"Bearer {token}"})

    def wait(self, what: str, pred: Any, timeout_s: float = SCAN_TIMEOUT_S) -> dict[str, Any]:
        t0 = time.monotonic()
        while True:
            st = self.status()
            if pred(st):
                return st
            assert st["state"] not in ("faulted", "estopped", "aborted"), st
            assert time.monotonic() - t0 < timeout_s, f"waiting for {what}: {st}"
            time.sleep(0.01)

    def kill9(self) -> None:
        assert self.proc is not None
        os.kill(self.proc.pid, signal.SIGKILL)
        self.proc.wait(10.0)
        self.proc = None

    def stop(self) -> None:
        """SIGTERM: the daemon's clean stop."""
        if self.proc is None:
            return
        self.proc.send_signal(signal.SIGTERM)
        try:
            assert self.proc.wait(60.0) == 0, self.log.read_text()[-3000:]
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait()
            self.proc = None


def _journal(state_dir: Path, sql: str, *args: Any) -> list[tuple[Any, ...]]:
    db = sqlite3.connect(f"file:{state_dir / 'journal.sqlite'}?mode=ro", uri=True)
    try:
        return db.execute(sql, args).fetchall()
    finally:
        db.close()


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """One uninterrupted scan of the recipe (in this process): its store checksums."""
    tmp = tmp_path_factory.mktemp("reference")
    recipe = tmp / "crash.yaml"
    recipe.write_text(RECIPE)
    svc = DaemonService(RIG, tmp / "state", time_scale=TIME_SCALE)
    svc.start()
    try:
        rec = svc.start_scan(ScanRequest(recipe_path=str(recipe), out=str(tmp / "ref.lf")))
        t0 = time.monotonic()
        while svc.state != DaemonState.DONE:
            assert svc.state in (DaemonState.SCANNING, DaemonState.COMPLETING), svc.status()
            assert time.monotonic() - t0 < SCAN_TIMEOUT_S
            time.sleep(0.02)
    finally:
        svc.close()
    store = LightFieldStore.open(rec.output, "r")
    assert store.is_complete
    return {"checksums": store.manifest["checksums"]}


def test_kill_9_at_random_points_then_restart_loses_and_duplicates_nothing(
        tmp_path: Path, request: pytest.FixtureRequest) -> None:
    rng = random.Random(SEED)
    # images_done to kill at: in the first orientation, mid-scan, in the last orientation
    points = [rng.randint(1, PER_ORIENT - 2), rng.randint(PER_ORIENT + 1, 3 * PER_ORIENT - 1),
              rng.randint(3 * PER_ORIENT + 1, N_IMAGES - 2)]
    delays_s = [rng.uniform(0.0, 0.15) for _ in points]  # ~ one step at this time scale
    recipe = tmp_path / "crash.yaml"
    recipe.write_text(RECIPE)
    out = tmp_path / "crash.lf"
    state_dir = tmp_path / "state"
    daemon = Daemon(state_dir, _free_port(), tmp_path / "daemon.log")
    killed_at: list[int] = []
    try:
        daemon.launch()  # it imports and opens its twins while the reference scans here
        reference: dict[str, Any] = request.getfixturevalue("reference")
        assert daemon.start()["state"] == "ready"
        r = daemon.post("/scans", {"recipe_path": str(recipe), "out": str(out)})
        assert r.status_code == 201, r.text
        scan_id = r.json()["id"]
        for point, delay_s in zip(points, delays_s, strict=True):
            daemon.wait(f"{point} images", lambda st, p=point: st["images_done"] >= p)
            time.sleep(delay_s)  # a random phase of the step, not a wait for anything
            daemon.kill9()
            done = _journal(state_dir, "SELECT COUNT(*) FROM steps WHERE committed = 1")[0][0]
            killed_at.append(int(done))
            assert done < N_IMAGES, "the scan finished before the kill"
            st = daemon.start()  # resumes at the first uncommitted step by itself
            assert st["scan_id"] == scan_id, st
            assert st["state"] in ("scanning", "completing", "done"), st
            assert st["images_done"] >= done
        daemon.wait("done", lambda st: st["state"] == "done")
        daemon.stop()
    finally:
        if daemon.proc is not None:
            daemon.kill9()
    print(f"killed at images_done {points} (+{[round(d, 3) for d in delays_s]} s): "
          f"{killed_at} committed; {daemon.starts} daemon starts, up after "
          f"{[round(t, 1) for t in daemon.up_s]} s")
    assert killed_at[0] < PER_ORIENT, "the first kill is in the first orientation"
    assert killed_at[-1] >= 3 * PER_ORIENT, "the last kill is in the last orientation"

    # the journal: one scan, done, every step of the frozen plan committed
    scans = _journal(state_dir, "SELECT id, state, images_done, images_total FROM scans")
    assert scans == [(scan_id, "done", N_IMAGES, N_IMAGES)]
    steps = _journal(state_dir, "SELECT idx, committed, committed_at FROM steps ORDER BY idx")
    assert [s[0] for s in steps] == list(range(N_IMAGES))
    assert all(c == 1 and at is not None for _, c, at in steps)
    committed_at = {idx: at for idx, _, at in steps}
    # resumed once per kill, each time from the interrupted state
    events = [json.loads(d) for (d,) in _journal(
        state_dir, "SELECT data_json FROM events WHERE kind = 'transition' ORDER BY id")]
    assert sum(e["event"] == "found_interrupted" for e in events) == len(points)

    # raw captures: one per image, no temporary file left, none re-captured after its commit
    raw = out / "raw"
    assert len(list(raw.glob("*.png"))) == len(list(raw.glob("*.json"))) == N_IMAGES
    assert not [p.name for p in raw.iterdir() if p.name.startswith(".")]
    for side_path in raw.glob("*.json"):
        side = json.loads(side_path.read_text())
        assert (out / "raw" / side["image"]).is_file()
        assert side["captured_at"] <= committed_at[side["step"]], \
            f"step {side['step']} was captured again after it was committed"

    # the slab: complete, every checksum verified, identical to the uninterrupted scan's
    store = LightFieldStore.open(out, "r")
    assert store.is_complete and store.missing_images() == []
    assert store.manifest["checksums"] == reference["checksums"]
    lf = open_lightfield(out, verify=True)
    assert len(lf.slabs) == N_ORIENT

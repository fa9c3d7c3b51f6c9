"""The runner and the service against a fake engine (no hardware, no twins): sequencing,
states, pause points, suspend, faults, e-stop and resume. The engine against the twins is
tested in test_daemon_scan / test_daemon_control."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np
import pytest

from lightslab.daemon import (
    DaemonService,
    DaemonState,
    DeviceHealth,
    ScanRequest,
    StateConflict,
    Stopped,
    grid_order,
)
from lightslab.drivers import CommunicationError, Frame
from lightslab.lightfield import LightFieldStore

REPO = Path(__file__).resolve().parents[1]
RIG = REPO / "configs" / "rigs" / "sim.yaml"
RECIPE = """name: fake
uv_samples: [3, 2]
st_samples: [16, 16]
turntable_deg: [0, 120, 240]
slab: {uv_x_mm: [-100, 100], uv_y_mm: [-50, 50], st_size_mm: [250, 250]}
"""


class FakeEngine:
    """Moves at once; captures a 256 x 256 image whose value encodes the pose. Hooks:
    ``before_move(step_no)`` may raise, ``unsafe`` is polled by ``safe``."""

    def __init__(self) -> None:
        self.moves: list[dict[str, float]] = []
        self.captures = 0
        self.parked = 0
        self.homed = 0
        self.unsafe: str = ""
        self.before_move: Callable[[int], None] | None = None
        self.move_delay_s = 0.0
        self._stop = threading.Event()
        self.pose = {"x": 0.0, "y": 0.0, "pan": 0.0, "tilt": 0.0, "turntable": 0.0}

    def home(self) -> None:
        self._stop.clear()
        self.homed += 1

    def prepare(self, exposure_s: float, gain_db: float) -> None:
        pass

    def move(self, pose: Mapping[str, float], timeout_s: float,
             tolerance: Mapping[str, float] | None = None) -> dict[str, float]:
        if self._stop.is_set():
            raise Stopped("e-stopped")
        if self.before_move is not None:
            self.before_move(len(self.moves))
        self.moves.append(dict(pose))
        end = time.monotonic() + self.move_delay_s
        while time.monotonic() < end:
            if self._stop.is_set():
                raise Stopped("e-stopped")
            time.sleep(0.002)
        self.pose.update(pose)
        return dict(self.pose)

    def sim_sleep(self, seconds: float) -> None:
        if self._stop.is_set():
            raise Stopped("e-stopped")

    def now(self) -> float:
        return time.monotonic()

    def capture(self, not_before_s: float, timeout_s: float) -> Frame:
        self.captures += 1
        v = int(abs(self.pose["x"]) + abs(self.pose["turntable"]) * 10) % 256  # x in mm
        img = np.full((256, 256, 3), v, np.uint8)
        return Frame(img, time.monotonic(), 0.01, 0.0, self.captures)

    def safe(self) -> tuple[bool, str]:
        return (not self.unsafe, self.unsafe)

    def park(self, timeout_s: float = 60.0) -> None:
        self.parked += 1
        self.pose.update(x=0.0, y=0.0, pan=0.0, tilt=0.0)

    def estop(self) -> None:
        self._stop.set()

    def reset(self) -> None:
        self._stop.clear()

    def health(self) -> list[DeviceHealth]:
        return [DeviceHealth(name="fake", backend="fake", ok=True)]

    def close(self) -> None:
        pass


def wait_for(pred: Callable[[], bool], timeout_s: float = 20.0) -> None:
    end = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > end:
            raise AssertionError("timed out")
        time.sleep(0.01)


@pytest.fixture
def recipe(tmp_path: Path) -> Path:
    p = tmp_path / "fake.yaml"
    p.write_text(RECIPE)
    return p


def make(tmp_path: Path, engine: FakeEngine, resume: bool = True) -> DaemonService:
    svc = DaemonService(RIG, tmp_path / "state", engine_factory=lambda scene: engine,
                        resume=resume)
    svc.start()
    return svc


def transitions(svc: DaemonService) -> list[tuple[str, str]]:
    assert svc.events is not None
    return [(e.data["source"], e.data["target"]) for e in svc.events.since(0)
            if e.kind == "transition"]


def committed(svc: DaemonService, scan_id: str) -> list[int]:
    assert svc.journal is not None
    return [s.index for s, c in svc.journal.steps(scan_id) if c]


def test_full_run_in_plan_order(tmp_path: Path, recipe: Path) -> None:
    eng = FakeEngine()
    svc = make(tmp_path, eng)
    try:
        rec = svc.start_scan(ScanRequest(recipe_path=str(recipe), out=str(tmp_path / "a.lf")))
        wait_for(lambda: svc.state == DaemonState.DONE)
        order = [(k, iv, iu) for k, iv, iu in grid_order(3, 2, 3, "serpentine")]
        assert len(eng.moves) == len(order) == 18
        # serpentine: consecutive steps are neighbours (one uv index apart or a turntable turn)
        assert [(m["turntable"], m["x"]) for m in eng.moves][:4] == [
            (0.0, -100.0), (0.0, 0.0), (0.0, 100.0), (0.0, 100.0)]  # mm
        assert eng.parked == 1
        assert committed(svc, rec.id) == list(range(18))
        store = LightFieldStore.open(rec.output, "r")
        assert store.is_complete
        assert store.metadata["complete"] is True
        path = transitions(svc)
        assert path == [("idle", "homing"), ("homing", "ready"), ("ready", "scanning"),
                        ("scanning", "completing"), ("completing", "done")]
        assert all(e.data["cause"] for e in svc.events.since(0) if e.kind == "transition")  # type: ignore[union-attr]
        assert svc.get_scan(rec.id).state == DaemonState.DONE
        with pytest.raises(StateConflict):
            svc.pause()
    finally:
        svc.close()


def test_pause_lands_after_the_capture_is_committed(tmp_path: Path, recipe: Path) -> None:
    eng = FakeEngine()
    eng.move_delay_s = 0.05
    svc = make(tmp_path, eng)
    try:
        rec = svc.start_scan(ScanRequest(recipe_path=str(recipe), out=str(tmp_path / "a.lf")))
        wait_for(lambda: svc.status().images_done >= 3)
        svc.pause()
        wait_for(lambda: svc.state == DaemonState.PAUSED)
        n = svc.status().images_done
        assert n == eng.captures  # every capture made is committed before pausing
        time.sleep(0.3)
        assert svc.status().images_done == n and eng.captures == n
        svc.resume()
        wait_for(lambda: svc.state == DaemonState.DONE)
        assert committed(svc, rec.id) == list(range(18))
        assert ("pausing", "paused") in transitions(svc)
    finally:
        svc.close()


def test_abort_parks_and_keeps_what_was_committed(tmp_path: Path, recipe: Path) -> None:
    eng = FakeEngine()
    eng.move_delay_s = 0.05
    svc = make(tmp_path, eng)
    try:
        rec = svc.start_scan(ScanRequest(recipe_path=str(recipe), out=str(tmp_path / "a.lf")))
        wait_for(lambda: svc.status().images_done >= 2)
        svc.abort()
        wait_for(lambda: svc.state == DaemonState.ABORTED)
        assert eng.parked == 1
        r = svc.get_scan(rec.id)
        assert r.state == DaemonState.ABORTED and 2 <= r.images_done < 18
        assert len(committed(svc, rec.id)) == r.images_done == eng.captures
        with pytest.raises(StateConflict):
            svc.resume(rec.id)  # an aborted scan is over
    finally:
        svc.close()


def test_unsafe_signal_suspends_and_repeats_the_step(tmp_path: Path, recipe: Path) -> None:
    eng = FakeEngine()
    svc = make(tmp_path, eng)
    real_capture = eng.capture

    def capture(not_before_s: float, timeout_s: float) -> Frame:
        f = real_capture(not_before_s, timeout_s)
        if eng.captures == 5:
            eng.unsafe = "interlock door open"  # opens during the exposure
        return f

    eng.capture = capture  # type: ignore[method-assign]
    try:
        rec = svc.start_scan(ScanRequest(recipe_path=str(recipe), out=str(tmp_path / "a.lf")))
        wait_for(lambda: svc.state == DaemonState.SUSPENDED)
        assert "door" in svc.status().message
        time.sleep(0.2)
        assert svc.state == DaemonState.SUSPENDED
        eng.unsafe = ""
        wait_for(lambda: svc.state == DaemonState.DONE)
        assert eng.captures == 19  # step 4's frame was discarded and taken again
        assert committed(svc, rec.id) == list(range(18))
        assert ("suspended", "scanning") in transitions(svc)
    finally:
        svc.close()


def test_device_fault_then_reset_and_resume(tmp_path: Path, recipe: Path) -> None:
    eng = FakeEngine()

    def fail(n: int) -> None:
        if n == 7 and not getattr(fail, "done", False):
            fail.done = True  # type: ignore[attr-defined]
            raise CommunicationError("turntable", "timeout", "no reply from unit 3")

    eng.before_move = fail
    svc = make(tmp_path, eng)
    try:
        rec = svc.start_scan(ScanRequest(recipe_path=str(recipe), out=str(tmp_path / "a.lf")))
        wait_for(lambda: svc.state == DaemonState.FAULTED)
        st = svc.status()
        assert st.last_error is not None and "turntable" in st.last_error
        assert svc.get_scan(rec.id).state == DaemonState.FAULTED
        with pytest.raises(StateConflict, match="reset"):
            svc.resume(rec.id)
        svc.reset()
        assert svc.state == DaemonState.INTERRUPTED
        svc.resume(rec.id)
        wait_for(lambda: svc.state == DaemonState.DONE)
        assert committed(svc, rec.id) == list(range(18))
        assert eng.captures == 18  # nothing captured twice
    finally:
        svc.close()


def test_estop_needs_reset(tmp_path: Path, recipe: Path) -> None:
    eng = FakeEngine()
    eng.move_delay_s = 0.2
    svc = make(tmp_path, eng)
    try:
        rec = svc.start_scan(ScanRequest(recipe_path=str(recipe), out=str(tmp_path / "a.lf")))
        wait_for(lambda: len(eng.moves) >= 2)
        t0 = time.monotonic()
        svc.estop()
        assert svc.state == DaemonState.ESTOPPED
        wait_for(lambda: svc._thread is not None and not svc._thread.is_alive(), 5.0)
        assert time.monotonic() - t0 < 1.0
        with pytest.raises(StateConflict):
            svc.resume(rec.id)
        svc.reset()
        svc.resume(rec.id)
        wait_for(lambda: svc.state == DaemonState.DONE)
        assert committed(svc, rec.id) == list(range(18))
    finally:
        svc.close()


def test_shutdown_leaves_interrupted_and_start_resumes(tmp_path: Path, recipe: Path) -> None:
    eng = FakeEngine()
    eng.move_delay_s = 0.03
    svc = make(tmp_path, eng)
    rec = svc.start_scan(ScanRequest(recipe_path=str(recipe), out=str(tmp_path / "a.lf")))
    wait_for(lambda: svc.status().images_done >= 4)
    svc.close()
    eng2 = FakeEngine()
    held = make(tmp_path, eng2, resume=False)
    try:
        assert held.state == DaemonState.INTERRUPTED
        assert held.get_scan(rec.id).state == DaemonState.INTERRUPTED
        assert eng2.moves == []
    finally:
        held.close()
    eng3 = FakeEngine()
    svc3 = make(tmp_path, eng3)
    try:
        wait_for(lambda: svc3.state == DaemonState.DONE)
        done_before = 18 - len(eng3.moves)
        assert done_before >= 4
        assert committed(svc3, rec.id) == list(range(18))
        # resumed at the first uncommitted step, in the frozen order
        assert svc3.journal is not None
        steps = [s for s, _ in svc3.journal.steps(rec.id)]
        assert eng3.moves[0] == steps[done_before].pose()
    finally:
        svc3.close()


def test_start_refuses_while_scanning_and_bad_output(tmp_path: Path, recipe: Path) -> None:
    eng = FakeEngine()
    eng.move_delay_s = 0.05
    svc = make(tmp_path, eng)
    try:
        (tmp_path / "notastore").mkdir()
        (tmp_path / "notastore" / "precious.txt").write_text("keep me")
        from lightslab.daemon import RecipeError

        with pytest.raises(RecipeError, match="notastore"):
            svc.start_scan(ScanRequest(recipe_path=str(recipe), out=str(tmp_path / "notastore")))
        assert (tmp_path / "notastore" / "precious.txt").read_text() == "keep me"
        svc.start_scan(ScanRequest(recipe_path=str(recipe), out=str(tmp_path / "a.lf")))
        with pytest.raises(StateConflict):
            svc.start_scan(ScanRequest(recipe_path=str(recipe), out=str(tmp_path / "b.lf")))
        svc.abort()
        wait_for(lambda: svc.state == DaemonState.ABORTED)
    finally:
        svc.close()

"""Operator control of a running scan on the sim rig, through the wire-protocol twins:
pause at a step boundary, abort and park, e-stop / reset / resume, suspend on the door
interlock or the lights, injected device faults of every protocol (and devices that stop
answering) ending in ``faulted`` with the device named, and no joint ever commanded beyond
its soft limits.

Every scan that finishes is checked against one uninterrupted reference scan of the same
recipe (per-image sha256 checksums of the store): interruptions must not change a byte.
The engine is the real :class:`RigEngine`, subclassed only to record what the twins' motion
plant is told (every joint target) and every frame captured, and to run a hook right after
a chosen capture, so faults and signals land at a known point of the step loop.
"""

from __future__ import annotations

import json
import sqlite3
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from pymodbus.client import ModbusTcpClient

from lightslab.daemon import (
    DaemonService,
    DaemonState,
    RigEngine,
    ScanRecord,
    ScanRequest,
    StateConflict,
)
from lightslab.drivers import Frame, load_rig_devices
from lightslab.lightfield import LightFieldStore

REPO = Path(__file__).resolve().parents[1]
RIG = REPO / "configs" / "rigs" / "sim.yaml"
SCENE = REPO / "configs" / "scenes" / "default.yaml"
TIME_SCALE = 50.0
# 2 orientations x 2 x 2 uv: eight images, each scan takes a couple of seconds.
RECIPE = f"""\
name: control
uv_samples: [2, 2]
st_samples: [32, 32]
turntable_deg: [0, 180]
slab: {{uv_x_mm: [-250, 250], uv_y_mm: [-125, 125], st_size_mm: [250, 250]}}
camera: {{exposure_s: 0.01, gain_db: 0, timeout_s: 1.0}}
settle: {{timeout_s: 10}}
reprojection: {{filter: area, workers: 2}}
scene: {SCENE}
"""
N_IMAGES = 8
SCAN_TIMEOUT_S = 60.0
# configs/rigs/sim.yaml: door {id: 10, input: 0}, key light {id: 10, coil: 0}, both on the
# Modbus twin's I/O unit; ModbusTwin.interlock_closed is that unit's discrete input 0.
DOOR_UNIT, DOOR_INPUT = 10, 0
LIGHT_UNIT, LIGHT_COIL = 10, 0
LIMITS = {name: j.limits for name, j in load_rig_devices(RIG).joints.items()}
TOLERANCE = {name: j.tolerance for name, j in load_rig_devices(RIG).joints.items()}


class RecordingEngine(RigEngine):
    """The real engine; records every joint target the twins' plant receives (homing
    included), every frame captured, and calls ``after_capture[n]`` (in the scan thread)
    right after the n-th capture (1-based), before the runner's safety check."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        # (monotonic s, joint, target SI, position when commanded SI)
        self.moves: list[tuple[float, str, float, float]] = []
        self.frames: list[Frame] = []
        self.after_capture: dict[int, Callable[[], None]] = {}
        plant = self.twins.plant
        plant_move = plant.move

        def move(name: str, target: float, v_max: float | None = None,
                 a_max: float | None = None) -> float:
            self.moves.append((time.monotonic(), name, float(target), plant.position(name)))
            return plant_move(name, target, v_max, a_max)

        plant.move = move  # every twin (GRBL, Dynamixel, Modbus) moves joints through this

    def capture(self, not_before_s: float, timeout_s: float) -> Frame:
        frame = super().capture(not_before_s, timeout_s)
        self.frames.append(frame)
        hook = self.after_capture.pop(len(self.frames), None)
        if hook is not None:
            hook()
        return frame


@dataclass
class Harness:
    svc: DaemonService
    engine: RecordingEngine
    recipe: Path
    out: Path
    record: ScanRecord | None = None

    # -- driving ---------------------------------------------------------------------
    def start_scan(self) -> ScanRecord:
        self.record = self.svc.start_scan(ScanRequest(recipe_path=str(self.recipe),
                                                      out=str(self.out)))
        return self.record

    @property
    def scan_id(self) -> str:
        assert self.record is not None
        return self.record.id

    def wait(self, pred: Callable[[], bool], what: str, timeout_s: float = SCAN_TIMEOUT_S,
             fail_on: frozenset[DaemonState] = frozenset()) -> float:
        """Poll ``pred`` until true; returns the wall seconds it took. Fails at once when
        the daemon enters a state of ``fail_on`` (naming its last error)."""
        t0 = time.monotonic()
        while not pred():
            st = self.svc.status()
            if st.state in fail_on:
                raise AssertionError(f"waiting for {what}: daemon went {st.state.value} "
                                     f"({st.last_error or st.message})")
            if time.monotonic() - t0 > timeout_s:
                raise AssertionError(f"waiting for {what}: timed out after {timeout_s:g} s "
                                     f"(state {st.state.value}, {st.images_done}/"
                                     f"{st.images_total}, {st.message!r}, {st.last_error!r})")
            time.sleep(0.01)
        return time.monotonic() - t0

    def wait_state(self, state: DaemonState, timeout_s: float = SCAN_TIMEOUT_S) -> float:
        bad = frozenset({DaemonState.FAULTED, DaemonState.ESTOPPED, DaemonState.ABORTED,
                         DaemonState.DONE}) - {state}
        return self.wait(lambda: self.svc.state == state, f"state {state.value}", timeout_s, bad)

    def wait_done(self, timeout_s: float = SCAN_TIMEOUT_S) -> float:
        return self.wait_state(DaemonState.DONE, timeout_s)

    def wait_images(self, n: int) -> None:
        self.wait(lambda: self.svc.status().images_done >= n, f"{n} images",
                  fail_on=frozenset({DaemonState.FAULTED, DaemonState.ESTOPPED}))

    def modbus_twin(self) -> Any:
        return self.engine.twins.twins["twin:modbus"]

    # -- what is on disk -------------------------------------------------------------
    def committed(self) -> dict[int, float | None]:
        """Step index -> committed_at (None when not committed), read from the journal file."""
        db = sqlite3.connect(f"file:{self.svc.state_dir / 'journal.sqlite'}?mode=ro", uri=True)
        try:
            rows = db.execute("SELECT idx, committed, committed_at FROM steps WHERE scan_id = ?",
                              (self.scan_id,)).fetchall()
        finally:
            db.close()
        return {int(i): (float(at) if c else None) for i, c, at in rows}

    def n_committed(self) -> int:
        return sum(at is not None for at in self.committed().values())

    def sidecars(self) -> dict[int, dict[str, Any]]:
        return {(d := json.loads(p.read_text()))["step"]: d
                for p in sorted((self.out / "raw").glob("*.json"))}

    def assert_within_soft_limits(self) -> None:
        """Every target any twin was ever told, homing and parking included, inside the
        rig file's soft limits; no limit switch tripped."""
        assert self.engine.moves, "no move was recorded"
        bad = [(j, t) for _, j, t, _ in self.engine.moves
               if not LIMITS[j][0] <= t <= LIMITS[j][1]]
        assert not bad, f"targets beyond the soft limits: {bad[:5]}"
        plant = self.engine.twins.plant
        assert not [j for j in LIMITS if plant.limit_tripped(j)], "a limit switch tripped"

    def assert_finished_identical(self, reference: dict[str, Any], extra_frames: int = 0) -> None:
        """Done; every step committed exactly once (no capture after its commit); raw files
        for every image; the slab byte-identical to the uninterrupted reference."""
        assert self.svc.state == DaemonState.DONE
        rec = self.svc.get_scan(self.scan_id)
        assert rec.state == DaemonState.DONE and rec.images_done == rec.images_total == N_IMAGES
        committed = self.committed()
        assert sorted(committed) == list(range(N_IMAGES))
        assert all(at is not None for at in committed.values()), committed
        sidecars = self.sidecars()
        assert sorted(sidecars) == list(range(N_IMAGES))
        assert len(list((self.out / "raw").glob("*.png"))) == N_IMAGES
        for idx, side in sidecars.items():
            at = committed[idx]
            assert at is not None and side["captured_at"] <= at, \
                f"step {idx} was captured again after it was committed"
        assert len(self.engine.frames) == N_IMAGES + extra_frames
        store = LightFieldStore.open(self.out, "r")
        assert store.is_complete
        assert store.manifest["checksums"] == reference["checksums"], \
            "the slab differs from the uninterrupted scan's"
        self.assert_within_soft_limits()


def _factory(engines: list[RecordingEngine]) -> Callable[[str | None], RecordingEngine]:
    def make(scene: str | None) -> RecordingEngine:
        eng = RecordingEngine(RIG, time_scale=TIME_SCALE, scene=scene)
        engines.append(eng)
        return eng
    return make


@pytest.fixture
def harness(tmp_path: Path) -> Iterator[Harness]:
    recipe = tmp_path / "control.yaml"
    recipe.write_text(RECIPE)
    engines: list[RecordingEngine] = []
    svc = DaemonService(RIG, tmp_path / "state", time_scale=TIME_SCALE,
                        engine_factory=_factory(engines))
    svc.start()
    try:
        assert svc.state == DaemonState.READY and len(engines) == 1
        yield Harness(svc, engines[0], recipe, tmp_path / "scan.lf")
    finally:
        svc.close()


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """One uninterrupted scan of the recipe: its store checksums."""
    tmp = tmp_path_factory.mktemp("reference")
    recipe = tmp / "control.yaml"
    recipe.write_text(RECIPE)
    engines: list[RecordingEngine] = []
    svc = DaemonService(RIG, tmp / "state", time_scale=TIME_SCALE,
                        engine_factory=_factory(engines))
    svc.start()
    try:
        h = Harness(svc, engines[0], recipe, tmp / "scan.lf")
        h.start_scan()
        h.wait_done()
        store = LightFieldStore.open(h.out, "r")
        assert store.is_complete and len(engines[0].frames) == N_IMAGES
        h.assert_within_soft_limits()
        return {"checksums": store.manifest["checksums"]}
    finally:
        svc.close()


def _no_progress_for(h: Harness, wall_s: float) -> None:
    """Nothing captured, committed or moved for ``wall_s`` (a few steps' worth of wall
    time, 15-20 simulated seconds): the daemon really holds still."""
    frames, moves, done = len(h.engine.frames), len(h.engine.moves), h.n_committed()
    end = time.monotonic() + wall_s
    while time.monotonic() < end:
        assert len(h.engine.frames) == frames, "a capture while holding"
        assert len(h.engine.moves) == moves, "a move while holding"
        assert h.svc.status().images_done == done
        time.sleep(0.02)
    assert h.n_committed() == done
    plant = h.engine.twins.plant
    assert not any(plant.is_moving(j) for j in LIMITS)


# -- pause / resume --------------------------------------------------------------------------
def test_pause_lands_at_a_step_boundary_and_resume_gives_the_same_slab(
        harness: Harness, reference: dict[str, Any]) -> None:
    h = harness
    h.start_scan()
    h.wait_images(2)
    st = h.svc.pause()
    assert st.state in (DaemonState.PAUSING, DaemonState.PAUSED)
    h.wait_state(DaemonState.PAUSED, 10.0)
    # the pause landed after the last capture was committed: nothing in flight
    done = h.svc.status().images_done
    assert 2 <= done < N_IMAGES
    assert len(h.engine.frames) == done == h.n_committed()
    _no_progress_for(h, 0.4)
    with pytest.raises(StateConflict):
        h.svc.pause()  # nothing to pause while paused
    h.svc.resume(h.scan_id)
    h.wait_done()
    h.assert_finished_identical(reference)


def test_pause_racing_the_step_boundary_still_pauses(
        harness: Harness, reference: dict[str, Any]) -> None:
    """The runner reaches the boundary after ``pause()`` set its flag but before the
    state machine took the ``pause`` event: the pause must still land (the boundary's
    ``paused_at_boundary`` must not be dropped, leaving the daemon stuck in ``pausing``)."""
    h = harness
    svc: Any = h.svc  # instance attributes are patched to order the two threads
    at_boundary = threading.Event()
    send, fire = svc._send, svc._fire

    def ordered_send(event: str, cause: str) -> None:
        if event == "pause":  # pause() holds the service lock here, its flag already set
            assert at_boundary.wait(10.0), "the runner never reached a step boundary"
        send(event, cause)

    def spying_fire(event: str, cause: str) -> None:
        if event == "paused_at_boundary":
            at_boundary.set()
        fire(event, cause)

    svc._send, svc._fire = ordered_send, spying_fire
    h.start_scan()
    h.wait_images(2)
    h.svc.pause()
    h.wait_state(DaemonState.PAUSED, 10.0)
    assert len(h.engine.frames) == h.svc.status().images_done == h.n_committed()
    h.svc.resume()
    h.wait_done()
    h.assert_finished_identical(reference)


class _GatedEvent(threading.Event):
    """An Event whose waiters, once it is set, return only after ``gate`` opens: the scan
    thread 'wakes up late' from a resume, deterministically."""

    def __init__(self, gate: threading.Event) -> None:
        super().__init__()
        self.gate = gate

    def wait(self, timeout: float | None = None) -> bool:
        got = super().wait(timeout)
        if got:
            assert self.gate.wait(10.0)
        return got


def test_pause_right_after_resume_is_not_lost(
        harness: Harness, reference: dict[str, Any]) -> None:
    """resume() then pause() before the scan thread woke from the first pause: the second
    pause must still land (not be cleared by the late wake-up, leaving 'pausing' while the
    scan runs to the end)."""
    h = harness
    h.start_scan()
    h.wait_images(2)
    h.svc.pause()
    h.wait_state(DaemonState.PAUSED, 10.0)
    gate = threading.Event()
    control: Any = h.svc._control  # the paused runner's flags
    control.resume = _GatedEvent(gate)
    h.svc.resume()
    h.svc.pause()
    gate.set()
    h.wait_state(DaemonState.PAUSED, 10.0)
    assert len(h.engine.frames) == h.svc.status().images_done == h.n_committed() < N_IMAGES
    h.svc.resume()
    h.wait_done()
    h.assert_finished_identical(reference)


def test_pause_pending_when_the_door_opens_lands_after_recovery(
        harness: Harness, reference: dict[str, Any]) -> None:
    """pausing -> suspended (door) -> door closed: the interrupted step is repeated and
    the pending pause then lands at the next boundary (not lost, not stuck)."""
    h = harness
    twin = h.modbus_twin()

    def pause_then_open_door() -> None:
        h.svc.pause()
        twin.interlock_closed = False

    h.engine.after_capture[3] = pause_then_open_door
    h.start_scan()
    h.wait_state(DaemonState.SUSPENDED, 20.0)
    twin.interlock_closed = True
    h.wait_state(DaemonState.PAUSED, 20.0)
    done = h.svc.status().images_done
    assert done == h.n_committed() == 3  # the discarded capture was repeated, then paused
    assert len(h.engine.frames) == done + 1
    _no_progress_for(h, 0.3)
    h.svc.resume()
    h.wait_done()
    h.assert_finished_identical(reference, extra_frames=1)


# -- abort, e-stop -------------------------------------------------------------------------
@pytest.mark.parametrize("when", ["scanning", "paused"])
def test_abort_stops_cleanly_and_parks_the_gantry(harness: Harness, when: str) -> None:
    h = harness
    h.start_scan()
    h.wait_images(2)
    if when == "paused":
        h.svc.pause()
        h.wait_state(DaemonState.PAUSED, 10.0)
    h.svc.abort()
    h.wait_state(DaemonState.ABORTED, 20.0)
    rec = h.svc.get_scan(h.scan_id)
    assert rec.state == DaemonState.ABORTED and rec.finished_at is not None
    assert 2 <= rec.images_done < N_IMAGES
    # stopped at a boundary: every capture taken was committed, nothing half done
    assert len(h.engine.frames) == rec.images_done == h.n_committed()
    assert isinstance(h.svc.engine, RigEngine)
    joints = h.svc.engine.rig.positions()  # read back over the wire
    for name in ("x", "y", "pan", "tilt"):
        assert abs(joints[name]) <= (TOLERANCE[name] or 1e-3), (name, joints[name])
    with pytest.raises(StateConflict, match="aborted"):
        h.svc.resume(h.scan_id)  # an aborted scan is over
    h.assert_within_soft_limits()


def test_estop_stops_at_once_needs_reset_then_resume_completes(
        harness: Harness, reference: dict[str, Any]) -> None:
    h = harness
    plant = h.engine.twins.plant
    h.start_scan()
    h.wait_images(2)
    h.wait(lambda: any(plant.is_moving(j) for j in LIMITS), "a move in progress", 10.0)
    st = h.svc.estop()
    t_estop = time.monotonic()
    assert st.state == DaemonState.ESTOPPED
    # every axis brakes at once (deceleration of a few ms at this time scale)
    h.wait(lambda: not any(plant.is_moving(j) for j in LIMITS), "every axis stopped", 1.0)
    h.wait(lambda: h.svc.get_scan(h.scan_id).state == DaemonState.ESTOPPED,
           "the journal records the e-stop", 10.0)
    _no_progress_for(h, 0.3)
    # Once estop() is back nothing is commanded to move (a Dynamixel stop is a goal write
    # at the present position: a "move" of less than a tick, not a move).
    moved = [m for m in h.engine.moves if m[0] > t_estop and abs(m[2] - m[3]) > 2e-3]
    assert not moved, f"commanded to move after the e-stop: {moved}"
    with pytest.raises(StateConflict, match="reset"):
        h.svc.resume(h.scan_id)
    with pytest.raises(StateConflict):
        h.svc.start_scan(ScanRequest(recipe_path=str(h.recipe), out=str(h.out) + "2"))
    assert h.n_committed() < N_IMAGES
    st = h.svc.reset()
    assert st.state == DaemonState.INTERRUPTED, st
    h.svc.resume(h.scan_id)
    h.wait_done()
    h.assert_finished_identical(reference)


def test_estop_during_a_slow_move_command_stops_the_rest_of_it(
        harness: Harness, reference: dict[str, Any]) -> None:
    """The turntable drive takes 1 s to acknowledge its move (longer than estop() waits for
    the call in flight): the e-stop stops every axis without waiting, and the rest of that
    step's move (the gantry's GRBL line, the Dynamixel sync write) must not go out after it."""
    h = harness
    axis: Any = h.engine.rig.axes["turntable"]
    move_to = axis.move_to
    in_send = threading.Event()
    slow = threading.Event()

    def slow_move_to(target: float) -> None:
        move_to(target)
        if slow.is_set():
            slow.clear()
            in_send.set()
            time.sleep(1.0)  # the drive's acknowledgement is late (the engine lock is held)

    axis.move_to = slow_move_to
    h.engine.after_capture[2] = slow.set  # step 2 (a uv move) starts with the slow one
    h.start_scan()
    assert in_send.wait(20.0), "the slow move command never came"
    plant = h.engine.twins.plant
    before = {j: plant.position(j) for j in ("x", "y", "pan", "tilt")}
    assert h.svc.estop().state == DaemonState.ESTOPPED
    t_back = time.monotonic()
    h.wait(lambda: h.svc.get_scan(h.scan_id).state == DaemonState.ESTOPPED,
           "the journal records the e-stop", 10.0)
    moved = [m for m in h.engine.moves if m[0] > t_back and abs(m[2] - m[3]) > 2e-3]
    assert not moved, f"commanded to move after the e-stop: {moved}"
    h.wait(lambda: not any(plant.is_moving(j) for j in LIMITS), "every axis at rest", 2.0)
    after = {j: plant.position(j) for j in before}
    assert after == pytest.approx(before, abs=2e-3), "the gantry went on to the next pose"
    st = h.svc.reset()
    assert st.state == DaemonState.INTERRUPTED, st
    h.svc.resume(h.scan_id)
    h.wait_done()
    h.assert_finished_identical(reference)


# -- suspend on the interlock / the lights -------------------------------------------------
def _set_light(twin: Any, on: bool) -> None:
    """Switch the key light's relay from outside the daemon (its own Modbus client)."""
    host, port = twin.address
    client = ModbusTcpClient(host, port=port, timeout=2.0)
    assert client.connect()
    try:
        assert not client.write_coil(LIGHT_COIL, on, device_id=LIGHT_UNIT).isError()
    finally:
        client.close()


@pytest.mark.parametrize("signal", ["door", "light"])
def test_unsafe_signal_suspends_then_resumes_by_itself_repeating_the_step(
        harness: Harness, reference: dict[str, Any], signal: str) -> None:
    h = harness
    cfg = load_rig_devices(RIG).config
    assert (cfg.interlocks["door"].id, cfg.interlocks["door"].input) == (DOOR_UNIT, DOOR_INPUT)
    assert (cfg.lights["key"].id, cfg.lights["key"].coil) == (LIGHT_UNIT, LIGHT_COIL)
    twin = h.modbus_twin()
    assert DOOR_UNIT in twin.ios

    def make_unsafe() -> None:  # right after capture 3, before the runner checks safety
        if signal == "door":
            twin.interlock_closed = False
        else:
            _set_light(twin, False)

    h.engine.after_capture[3] = make_unsafe
    h.start_scan()
    h.wait_state(DaemonState.SUSPENDED, 20.0)
    st = h.svc.status()
    assert st.message == ("interlock door open" if signal == "door" else "light key off")
    interrupted = st.step
    committed = h.committed()
    assert committed[interrupted] is None, "the interrupted step must not be committed"
    assert st.images_done == h.n_committed() == 2  # the third capture was discarded
    discarded = h.engine.frames[2]
    _no_progress_for(h, 0.3)
    assert h.svc.state == DaemonState.SUSPENDED
    if signal == "door":
        twin.interlock_closed = True
    else:
        _set_light(twin, True)
    h.wait_done()
    h.assert_finished_identical(reference, extra_frames=1)
    # the interrupted step was captured again, after the signal came back
    side = h.sidecars()[interrupted]
    assert side["sequence"] != discarded.sequence
    assert side["timestamp_s"] > discarded.timestamp_s
    transitions = [(e.data["event"], e.data["cause"])
                   for e in h.svc.events_since(0) if e.kind == "transition"]
    assert ("suspend", st.message) in transitions
    assert any(ev == "recover" for ev, _ in transitions)


def test_shutdown_while_suspended_leaves_the_scan_interrupted_and_start_resumes_it(
        harness: Harness, reference: dict[str, Any]) -> None:
    """The daemon stopped while the door is open: no park move with the door open, the
    scan is left ``interrupted`` (not aborted, not faulted), and the next start resumes it."""
    h = harness
    twin = h.modbus_twin()
    h.engine.after_capture[3] = lambda: setattr(twin, "interlock_closed", False)
    h.start_scan()
    h.wait_state(DaemonState.SUSPENDED, 20.0)
    n_moves = len(h.engine.moves)
    h.svc.close()
    assert len(h.engine.moves) == n_moves, "the gantry moved while the door was open"
    db = sqlite3.connect(f"file:{h.svc.state_dir / 'journal.sqlite'}?mode=ro", uri=True)
    try:
        state, error = db.execute("SELECT state, last_error FROM scans WHERE id = ?",
                                  (h.scan_id,)).fetchone()
    finally:
        db.close()
    assert (state, error) == (DaemonState.INTERRUPTED.value, None)
    engines: list[RecordingEngine] = []
    again = DaemonService(RIG, h.svc.state_dir, time_scale=TIME_SCALE,
                          engine_factory=_factory(engines))
    try:
        again.start()  # resume on start is the default (the new twins' door is closed)
        h2 = Harness(again, engines[0], h.recipe, h.out, h.record)
        h2.wait_done()
        assert len(engines[0].frames) == N_IMAGES - 2  # two were committed before
        h2.engine.frames[:0] = h.engine.frames[:2]  # ... by the first daemon
        h2.assert_finished_identical(reference)
    finally:
        again.close()


# -- device faults ---------------------------------------------------------------------------
@dataclass(frozen=True)
class FaultCase:
    port: str  # the TwinSet port ("camera": the camera twin)
    kind: str  # a FaultInjector kind the twin understands
    target: int | str | None
    count: int
    value: float | None
    names: tuple[str, ...]  # last_error must name one of these devices
    faults: tuple[str, ...]  # ... and contain one of these


# Counts of the "stops answering" faults: enough to outlast the driver's retries (the
# camera makes 1500 simulated frames per wall second at this time scale); the injector
# scans its queue per request, so a million would slow the twin itself down.
FAULTS = {
    # Dynamixel: servo 1 (pan) latches an overload in its hardware error status
    "dynamixel-hardware-error": FaultCase("twin:dynamixel", "overload", 1, 1, None,
                                          ("pan",), ("overload",)),
    # Dynamixel: servo 2 (tilt) stops answering: the bus times out
    "dynamixel-timeout": FaultCase("twin:dynamixel", "drop", 2, 200, None,
                                   ("tilt",), ("timeout",)),
    # Modbus: the turntable drive (unit 3) goes into overload alarm
    "modbus-alarm": FaultCase("twin:modbus", "overload", 3, 1, None,
                              ("turntable",), ("overload",)),
    # Modbus: the link stops answering (drives and the door/light I/O unit alike)
    "modbus-hung": FaultCase("twin:modbus", "drop", None, 2000, None,
                             ("turntable", "door", "key", "modbus"), ("timeout",)),
    # GRBL: the controller raises ALARM:1 (hard limit)
    "grbl-alarm": FaultCase("twin:grbl", "alarm", None, 1, 1, ("x", "y", "grbl"),
                            ("ALARM:1",)),
    # camera: frames stop arriving (a hung camera)
    "camera-hung": FaultCase("camera", "frame_drop", None, 20000, None, ("camera",),
                             ("no_frame", "timeout")),
}


def test_device_faults_of_every_protocol_end_faulted_naming_the_device_then_reset_and_resume(
        harness: Harness, reference: dict[str, Any]) -> None:
    """One scan meets every fault of ``FAULTS`` in turn (each right after the next capture,
    so the following step's device calls meet it): each ends in ``faulted`` within the
    device timeouts, ``last_error`` naming the device and the fault; resume is refused
    until ``reset``; reset + resume goes on; the final slab is the uninterrupted one."""
    h = harness
    injected: list[float] = []
    report: list[str] = []
    discarded_total = 0
    for n, (name, case) in enumerate(FAULTS.items()):
        twin = h.engine.twins.camera if case.port == "camera" else h.engine.twins.twins[case.port]

        def inject(case: FaultCase = case, twin: Any = twin) -> None:
            twin.faults.inject(case.kind, count=case.count, value=case.value, target=case.target)
            injected.append(time.monotonic())

        h.engine.after_capture[len(h.engine.frames) + 1] = inject
        if n == 0:
            h.start_scan()
        else:
            h.svc.resume(h.scan_id)
        h.wait(lambda: h.svc.state == DaemonState.FAULTED, f"{name}: faulted", 30.0,
               frozenset({DaemonState.DONE, DaemonState.ESTOPPED}))
        to_fault_s = time.monotonic() - injected[-1]
        # every device call is bounded: a fault or a silent device ends in faulted, in time
        assert to_fault_s < 15.0, f"{name}: faulted only {to_fault_s:.1f} s after the fault"
        st = h.svc.status()
        err = st.last_error or ""
        assert any(err.startswith(d) for d in case.names), f"{name}: {err}"
        assert any(f in err for f in case.faults), f"{name}: {err}"
        sick = [d.name for d in st.devices if not d.ok]  # GET /status's device health
        assert any(d in case.names for d in sick), f"{name}: health {st.devices}"
        rec = h.svc.get_scan(h.scan_id)
        assert rec.state == DaemonState.FAULTED and rec.last_error == err, name
        # what was captured before the fault is committed; at most the capture whose
        # safety check failed (a Modbus link that stops answering) is discarded
        discarded = len(h.engine.frames) - rec.images_done - discarded_total
        assert discarded in (0, 1), (name, discarded)
        discarded_total += discarded
        assert rec.images_done == h.n_committed() < N_IMAGES, name
        with pytest.raises(StateConflict, match="reset"):
            h.svc.resume(h.scan_id)  # recovery needs an explicit reset
        twin.faults.clear()
        st = h.svc.reset()
        assert st.state == DaemonState.INTERRUPTED and st.last_error is None, (name, st)
        assert all(d.ok for d in st.devices), (name, st.devices)
        report.append(f"{name}: faulted {to_fault_s:.2f} s after injection: {err}")
    h.svc.resume(h.scan_id)
    h.wait_done()
    h.assert_finished_identical(reference, extra_frames=discarded_total)
    print("\n" + "\n".join(report))


def test_door_opening_mid_move_stops_the_move_and_suspends(
        harness: Harness, reference: dict[str, Any]) -> None:
    """The interlock is read during moves too: a door opened while the turntable turns to
    the next orientation stops that move short of its target; closing the door repeats the
    step and the slab is still identical."""
    h = harness
    twin = h.modbus_twin()
    plant = h.engine.twins.plant
    opened: list[float] = []
    plant_move = plant.move

    def move(name: str, target: float, v_max: float | None = None,
             a_max: float | None = None) -> float:
        out = plant_move(name, target, v_max, a_max)
        if name == "turntable" and abs(target) > 1.0 and not opened:  # the 90 degree turn
            opened.append(target)
            twin.interlock_closed = False
        return out

    plant.move = move
    h.start_scan()
    h.wait_state(DaemonState.SUSPENDED, 20.0)
    assert opened and h.svc.status().message == "interlock door open"
    time.sleep(0.1)
    stopped_at = plant.position("turntable")
    assert abs(stopped_at - opened[0]) > 0.05, "the move was not stopped"
    assert not plant.is_moving("turntable")
    _no_progress_for(h, 0.3)
    twin.interlock_closed = True
    h.wait_done()
    h.assert_finished_identical(reference)

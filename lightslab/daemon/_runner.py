"""The runner: the daemon's state machine and the step loop of a scan (pymmcore-plus's
``MDARunner`` role). It sequences; the :class:`~lightslab.daemon.Engine` touches hardware.

Pause points are the step boundaries: a pause takes effect after the current capture is
committed. An unsafe signal (interlock open, light off) suspends the scan; it goes on by
itself when the signal recovers and repeats the interrupted step. Reprojection, the raw
capture, the store and the journal run in a worker pool so the next move overlaps them.
"""

from __future__ import annotations

import json
import logging
import os
import threading
import time
from collections import OrderedDict, deque
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from statemachine import State, StateMachine

from lightslab.calibration import KeystoneMap, LensModel, build_keystone_map
from lightslab.drivers import Frame
from lightslab.lightfield import LightFieldStore, LightSlab

from ._engine import Engine, Unsafe
from ._journal import Journal
from ._models import DaemonState
from ._plan import ScanGeometry, Step
from ._recipe import Recipe

log = logging.getLogger("lightslab.daemon")


class DaemonMachine(StateMachine):
    """States and transitions of the daemon (drawn in ``docs/daemon.md``)."""

    idle = State(initial=True)
    homing = State()
    ready = State()
    scanning = State()
    pausing = State()
    paused = State()
    suspended = State()
    completing = State()
    done = State()
    aborting = State()
    aborted = State()
    faulted = State()
    estopped = State()
    interrupted = State()

    home = (idle.to(homing) | ready.to(homing) | done.to(homing) | aborted.to(homing)
            | interrupted.to(homing))
    homed = homing.to(ready)
    found_interrupted = ready.to(interrupted)
    start = (ready.to(scanning) | done.to(scanning) | aborted.to(scanning)
             | interrupted.to(scanning))
    pause = scanning.to(pausing)
    paused_at_boundary = pausing.to(paused)
    resume = paused.to(scanning)
    suspend = scanning.to(suspended) | pausing.to(suspended)
    recover = suspended.to(scanning)
    complete = scanning.to(completing) | pausing.to(completing)
    finish = completing.to(done)
    abort = (scanning.to(aborting) | pausing.to(aborting) | paused.to(aborting)
             | suspended.to(aborting))
    parked = aborting.to(aborted)
    fault = (homing.to(faulted) | ready.to(faulted) | scanning.to(faulted) | pausing.to(faulted)
             | paused.to(faulted) | suspended.to(faulted) | completing.to(faulted)
             | aborting.to(faulted) | interrupted.to(faulted) | done.to(faulted)
             | aborted.to(faulted) | idle.to(faulted))
    estop = (idle.to(estopped) | homing.to(estopped) | ready.to(estopped)
             | scanning.to(estopped) | pausing.to(estopped) | paused.to(estopped)
             | suspended.to(estopped) | completing.to(estopped) | done.to(estopped)
             | aborting.to(estopped) | aborted.to(estopped) | faulted.to(estopped)
             | interrupted.to(estopped))
    reset = faulted.to(homing) | estopped.to(homing)

    def __init__(self, on_change: Callable[[str, str, str, str], None]) -> None:
        self._on_change = on_change
        super().__init__()

    def on_transition(self, event: str, source: State, target: State, cause: str = "") -> None:
        self._on_change(event, source.id, target.id, cause)

    @property
    def state(self) -> DaemonState:
        return DaemonState(next(iter(self.configuration)).id)


def transitions_table() -> list[tuple[str, str, str]]:
    """(source, event, target) of every transition, for the docs and tests."""
    return [(s.id, t.event, t.target.id) for s in DaemonMachine.states  # type: ignore[attr-defined]
            for t in s.transitions]


# -- the step loop ---------------------------------------------------------------------------
@dataclass
class Control:
    """Requests from the service to the step loop (set from other threads)."""

    pause: threading.Event = field(default_factory=threading.Event)
    abort: threading.Event = field(default_factory=threading.Event)
    resume: threading.Event = field(default_factory=threading.Event)
    #: the daemon is shutting down: stop at the boundary, leave the scan interrupted
    shutdown: threading.Event = field(default_factory=threading.Event)


def _write_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _fsync_file(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


class KeystoneCache:
    """Keystone maps by the pose read back (x, y, pan, tilt): the st plane is fixed in the
    world, so the maps of one uv sample repeat across orientations. Bounded (LRU)."""

    def __init__(self, slab_world: LightSlab, lens: LensModel, geometry: ScanGeometry,
                 capacity: int = 128) -> None:
        self.slab, self.lens, self.geometry = slab_world, lens, geometry
        self.capacity = capacity
        self._maps: OrderedDict[tuple[float, ...], KeystoneMap] = OrderedDict()
        self._lock = threading.Lock()
        self.built = 0

    def get(self, joints: dict[str, float]) -> KeystoneMap:
        key = tuple(round(joints.get(n, 0.0), 9) for n in ("x", "y", "pan", "tilt"))
        with self._lock:
            km = self._maps.get(key)
            if km is not None:
                self._maps.move_to_end(key)
                return km
        km = build_keystone_map(self.slab, self.geometry.T_world_cam(joints), self.lens)
        with self._lock:
            self._maps[key] = km
            self.built += 1
            while len(self._maps) > self.capacity:
                self._maps.popitem(last=False)
        return km


@dataclass
class StepTimes:
    """Wall seconds per part of one image."""

    move_s: float = 0.0
    settle_s: float = 0.0
    capture_s: float = 0.0
    reprojection_s: float = 0.0
    store_s: float = 0.0
    step_s: float = 0.0


class ScanRunner:
    """Runs the uncommitted steps of one scan. ``fire(event, cause)`` drives the state
    machine; ``on_commit(step, done)`` reports progress."""

    def __init__(self, scan_id: str, recipe: Recipe, slabs_world: LightSlab | None,
                 engine: Engine, journal: Journal, store: LightFieldStore | None,
                 geometry: ScanGeometry, lens: LensModel, control: Control,
                 fire: Callable[[str, str], None],
                 on_commit: Callable[[Step, int, StepTimes], None],
                 on_step: Callable[[Step], None] | None = None, *,
                 raw_dir: Path | None = None, phase: int | None = None) -> None:
        """``store=None`` (a calibration scan): captures are kept raw in ``raw_dir``, with
        no reprojection; ``phase`` runs only the steps of that ``k``."""
        self.scan_id, self.recipe, self.engine, self.journal = scan_id, recipe, engine, journal
        self.store, self.geometry, self.control, self.fire = store, geometry, control, fire
        self.on_commit, self.on_step = on_commit, on_step
        self.phase = phase
        self.cache = KeystoneCache(slabs_world, lens, geometry) if slabs_world is not None \
            else None
        if raw_dir is None:
            assert store is not None
            raw_dir = store.path / "raw"
        self.raw_dir = raw_dir
        self._store_lock = threading.Lock()
        self.tolerance = self._tolerance()

    def _tolerance(self) -> dict[str, float] | None:
        s = self.recipe.settle
        if s.tolerance_mm is None and s.tolerance_deg is None:
            return None
        out: dict[str, float] = {}
        if s.tolerance_mm is not None:
            out.update(x=s.tolerance_mm, y=s.tolerance_mm)
        if s.tolerance_deg is not None:
            out.update({n: float(np.radians(s.tolerance_deg)) for n in ("pan", "tilt", "turntable")})
        return out

    # -- boundary handling --------------------------------------------------------------
    def _drain(self, inflight: deque[Future[None]]) -> None:
        while inflight:
            inflight.popleft().result()

    def _reap(self, inflight: deque[Future[None]], limit: int) -> None:
        while inflight and (inflight[0].done() or len(inflight) > limit):
            inflight.popleft().result()

    def _boundary(self, inflight: deque[Future[None]]) -> str:
        """Pause/abort point: ``"go"``, ``"aborted"`` or ``"interrupted"`` (shutdown)."""
        c = self.control
        if c.abort.is_set():
            return "aborted"
        if c.shutdown.is_set():
            return "interrupted"
        if c.pause.is_set():
            self._drain(inflight)  # the pause lands after the capture is committed
            self.fire("paused_at_boundary", "pause requested; step boundary reached")
            while not (c.resume.wait(0.05) or c.abort.is_set() or c.shutdown.is_set()):
                self.engine.sim_sleep(0.0)  # raises if e-stopped meanwhile
            # The pause flag is cleared by the service's resume(), not here: a pause asked
            # for right after that resume, before this thread woke, would be lost (the
            # daemon showing "pausing" while the scan runs on to the end).
            c.resume.clear()
            if c.abort.is_set():
                return "aborted"
            if c.shutdown.is_set():
                return "interrupted"
        return "go"

    def _wait_safe(self, why: str, inflight: deque[Future[None]]) -> str:
        """Suspended until the signal recovers: ``"go"``, or ``"aborted"`` /
        ``"interrupted"`` (a shutdown while suspended leaves the scan interrupted, to be
        resumed at the next start, instead of parking the gantry with the door open and
        sending ``parked`` from ``suspended``, which the machine refuses)."""
        self._drain(inflight)
        self.fire("suspend", why)
        while True:
            if self.control.abort.is_set():
                return "aborted"
            if self.control.shutdown.is_set():
                return "interrupted"
            self.engine.sim_sleep(0.0)
            ok, _ = self.engine.safe()
            if ok:
                self.fire("recover", "signal recovered; repeating the interrupted step")
                if self.control.pause.is_set():
                    # A pause asked for before the suspension (pausing -> suspended ->
                    # scanning) is still pending: without this the boundary's
                    # paused_at_boundary is refused from scanning and the loop waits for a
                    # resume that the daemon, showing "scanning", can never accept.
                    self.fire("pause", "pause requested before the suspension; still pending")
                return "go"
            time.sleep(0.05)

    # -- the loop ---------------------------------------------------------------------------
    def run(self) -> str:
        """Returns ``"done"``, ``"aborted"`` or ``"interrupted"``; device errors and e-stops propagate (after
        what was captured is committed)."""
        r = self.recipe
        todo = [s for s, committed in self.journal.steps(self.scan_id)
                if not committed and (self.phase is None or s.k == self.phase)]
        self.engine.prepare(r.camera.exposure_s, r.camera.gain_db)
        if r.keep_raw or self.store is None:
            self.raw_dir.mkdir(exist_ok=True)
        workers = r.reprojection.workers
        inflight: deque[Future[None]] = deque()
        with ThreadPoolExecutor(workers, thread_name_prefix="reproject") as pool:
            try:
                for step in todo:
                    if (verdict := self._boundary(inflight)) != "go":
                        return verdict
                    if self.on_step is not None:
                        self.on_step(step)
                    t0 = time.perf_counter()
                    while True:
                        ok, why = self.engine.safe()
                        if not ok:
                            if (verdict := self._wait_safe(why, inflight)) != "go":
                                return verdict
                            continue
                        tm = StepTimes()
                        try:
                            joints = self.engine.move(step.pose(), r.settle.timeout_s,
                                                      self.tolerance)
                        except Unsafe as exc:  # stopped mid-move: suspend, then redo the step
                            if (verdict := self._wait_safe(str(exc), inflight)) != "go":
                                return verdict
                            t0 = time.perf_counter()
                            continue
                        t1 = time.perf_counter()
                        tm.move_s = t1 - t0
                        self.engine.sim_sleep(r.settle.dwell_s)
                        not_before = self.engine.now()
                        t2 = time.perf_counter()
                        tm.settle_s = t2 - t1
                        frame = self.engine.capture(not_before, r.camera.timeout_s)
                        tm.capture_s = time.perf_counter() - t2
                        ok, why = self.engine.safe()
                        if ok:
                            break
                        # the frame is discarded
                        if (verdict := self._wait_safe(why, inflight)) != "go":
                            return verdict
                        t0 = time.perf_counter()
                    inflight.append(pool.submit(self._process, step, frame, joints, tm, t0,
                                                not_before))
                    self._reap(inflight, 2 * workers)
                self._drain(inflight)
            finally:
                # whatever was captured is committed, even on a fault or an e-stop
                for fut in inflight:
                    try:
                        fut.result()
                    except Exception:
                        log.exception("committing a capture failed")
        return "done"

    def _process(self, step: Step, frame: Frame, joints: dict[str, float], tm: StepTimes,
                 t0: float, not_before: float) -> None:
        t = time.perf_counter()
        st = None
        if self.cache is not None:
            km = self.cache.get(joints)
            rgb = np.ascontiguousarray(frame.image[..., ::-1]) if frame.image.ndim == 3 else \
                np.repeat(frame.image[..., None], 3, axis=2)
            st = km.apply(rgb, self.recipe.reprojection.filter)
        tm.reprojection_s = time.perf_counter() - t
        t = time.perf_counter()
        name = f"k{step.k}_v{step.iv:03d}_u{step.iu:03d}"
        if self.recipe.keep_raw or self.store is None:
            ok, png = cv2.imencode(".png", frame.image, [cv2.IMWRITE_PNG_COMPRESSION, 1])
            if not ok:
                raise OSError(f"{self.raw_dir}: could not encode capture {name}")
            _write_atomic(self.raw_dir / f"{name}.png", png.tobytes())
            sidecar = {
                "step": step.index, "k": step.k, "iv": step.iv, "iu": step.iu,
                "joints_commanded": step.pose(), "joints_read_back": joints,
                "units": "joints mm (x, y) and rad; T_world_cam in mm, OpenCV camera axes",
                "T_world_cam": self.geometry.T_world_cam(joints).tolist(),
                "timestamp_s": frame.timestamp_s, "not_before_s": not_before,
                "exposure_s": frame.exposure_s, "gain_db": frame.gain_db,
                "sequence": frame.sequence, "dropped_before": frame.dropped_before,
                "image": f"{name}.png", "captured_at": time.time(),
            }
            _write_atomic(self.raw_dir / f"{name}.json", json.dumps(sidecar, indent=1).encode())
        if self.store is not None:
            with self._store_lock:
                self.store.write_image(step.k, step.iv, step.iu, np.asarray(st, np.uint8))
                _fsync_file(self.store.chunk_path(step.k, step.iv, step.iu))
        tm.store_s = time.perf_counter() - t
        tm.step_s = time.perf_counter() - t0
        done = self.journal.commit_step(self.scan_id, step.index, tm.__dict__)
        self.on_commit(step, done, tm)

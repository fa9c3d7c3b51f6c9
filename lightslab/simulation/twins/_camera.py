"""A simulated UVC/V4L2 camera with the ``cv2.VideoCapture`` interface.

A loopback video device (v4l2loopback) needs a kernel module we cannot load here, so the
camera twin speaks the *OpenCV capture interface* instead of bytes: ``isOpened``, ``grab``,
``retrieve``, ``read``, ``set``, ``get``, ``release``. The drivers' OpenCV camera accepts
any object with that interface, so the same driver code runs on a real ``VideoCapture``
and on this twin; only the transport below OpenCV differs.

What it models, as V4L2 does: frames are exposed at ``fps`` in simulated time whether or
not anyone reads them, into a ring of ``buffers`` driver buffers; when every buffer is
full, new frames are dropped, so a reader that was busy (e.g. while the gantry moved)
first gets *stale* frames from before the move. ``CAP_PROP_POS_MSEC`` is the grabbed
frame's start-of-exposure time in ms of the twin's clock (:meth:`now`, seconds).
``CAP_PROP_EXPOSURE`` is in V4L2 ``exposure_time_absolute`` units of 100 us with
``CAP_PROP_AUTO_EXPOSURE`` = 1 meaning manual; ``CAP_PROP_GAIN`` is in dB.

Each retrieved frame is rendered at the pose the joints had at mid-exposure, in BGR (as
OpenCV delivers), by ``render(pose, exposure_s, gain_db) -> RGB uint8``: the simulation's
rig when given (:func:`sim_rig_renderer`), else a procedural pattern.

Faults (``self.faults.inject``): ``frame_drop`` (the next ``count`` frames never reach
the buffers), ``stale_frame`` (the next grab re-delivers the previous frame).
"""

from __future__ import annotations

import math
import threading
from collections import deque
from collections.abc import Callable, Mapping

import cv2
import numpy as np

from ._faults import FaultInjector
from ._plant import MotionPlant

RenderFn = Callable[[Mapping[str, float], float, float], np.ndarray]


def pattern_renderer(width: int = 160, height: int = 120) -> RenderFn:
    """A procedural scene: a checkerboard whose offset and rotation follow the pose, so
    any joint change shows. Exposure and gain scale the brightness linearly (gain in dB)."""
    v, u = np.mgrid[0:height, 0:width].astype(np.float32)
    u -= (width - 1) / 2.0
    v -= (height - 1) / 2.0

    def render(pose: Mapping[str, float], exposure_s: float, gain_db: float) -> np.ndarray:
        a = pose.get("turntable", 0.0)
        du = pose.get("x", 0.0) * 0.4 + pose.get("pan", 0.0) * 200.0  # x, y in mm
        dv = -pose.get("y", 0.0) * 0.4 + pose.get("tilt", 0.0) * 200.0
        ca, sa = math.cos(a), math.sin(a)
        uu = ca * (u + du) - sa * (v + dv)
        vv = sa * (u + du) + ca * (v + dv)
        check = ((np.floor(uu / 16.0) + np.floor(vv / 16.0)) % 2).astype(np.float32)
        shade = 60.0 + 140.0 * check + 40.0 * np.cos(uu / 23.0)
        level = shade * (exposure_s / 0.01) * 10.0 ** (gain_db / 20.0)
        grey = np.clip(level, 0, 255).astype(np.uint8)
        return np.stack([grey, np.roll(grey, 3, axis=1), 255 - grey], axis=-1)

    return render


def sim_rig_renderer(rig: object, lock: threading.RLock | None = None) -> RenderFn:
    """Render through the simulation's ``SimRig`` (``set_joint_positions`` + ``render``),
    so frames carry the scene's effects. ``lock`` serialises access to the rig.

    Random effects (noise, flicker) draw from a generator seeded by the scene's seed and
    the pose (to 1e-9 m or rad), so a frame taken at the same pose is the same frame: a scan
    resumed after a crash captures exactly what an uninterrupted one would have."""
    guard = lock if lock is not None else threading.RLock()
    seed = int(getattr(getattr(rig, "scene", None), "seed", 0))

    def render(pose: Mapping[str, float], exposure_s: float, gain_db: float) -> np.ndarray:
        del exposure_s, gain_db  # the scene's exposure/gain effect owns photometry
        # Keyed in m and rad (x, y arrive in mm), as before the joints went to mm.
        key = [seed] + [round(v * (1e6 if n in ("x", "y") else 1e9)) % (1 << 63)
                        for n, v in sorted(pose.items())]
        with guard:
            rig.set_joint_positions(dict(pose))  # type: ignore[attr-defined]
            rig.rng = np.random.default_rng(key)  # type: ignore[attr-defined]
            return rig.render()  # type: ignore[attr-defined]

    return render


class SimCameraTwin:
    """A ``cv2.VideoCapture``-like camera in a :class:`MotionPlant`'s simulated time."""

    def __init__(
        self,
        plant: MotionPlant,
        render: RenderFn | None = None,
        width: int = 160,
        height: int = 120,
        fps: float = 30.0,
        buffers: int = 4,
        faults: FaultInjector | None = None,
        grab_timeout_s: float = 1.0,
    ) -> None:
        self.plant = plant
        self.render_fn = render if render is not None else pattern_renderer(width, height)
        self.width, self.height = width, height
        self.fps = float(fps)
        self.buffers = buffers
        self.faults = faults if faults is not None else FaultInjector()
        self.grab_timeout_s = grab_timeout_s
        self.exposure_s = 0.01
        self.gain_db = 0.0
        self.auto_exposure = 3.0
        self.opened = True
        self.frames_rendered = 0
        self._lock = threading.Lock()
        self._t0 = plant.clock.now()
        self._queue: deque[int] = deque()
        self._last_filled = self._frame_index(self._t0) - 1
        self._skip: set[int] = set()
        self._grabbed: int | None = None
        self._previous: int | None = None

    # -- time ---------------------------------------------------------------------------
    def now(self) -> float:
        """The camera's clock (s): the time base of ``CAP_PROP_POS_MSEC``."""
        return self.plant.clock.now()

    def _frame_index(self, t: float) -> int:
        """Index of the last frame whose exposure has ended by time ``t``."""
        return math.floor((t - self.exposure_s) * self.fps)

    def _frame_time(self, k: int) -> float:
        return k / self.fps

    def _fill(self) -> None:
        newest = self._frame_index(self.now())
        if newest <= self._last_filled:
            return
        first = self._last_filled + 1
        if newest - first > 4 * self.buffers:  # long idle: only the first frames fit
            first_range = range(first, first + 4 * self.buffers)
        else:
            first_range = range(first, newest + 1)
        for k in first_range:
            if (fault := self.faults.take("frame_drop")) is not None:
                del fault
                self._skip.add(k)
            if k in self._skip:
                continue
            if len(self._queue) < self.buffers:
                self._queue.append(k)
        self._last_filled = newest

    # -- the VideoCapture interface ------------------------------------------------------
    def isOpened(self) -> bool:
        return self.opened

    def grab(self) -> bool:
        """Dequeue the oldest buffered frame, waiting (in simulated time) for one."""
        if not self.opened:
            return False
        with self._lock:
            if self.faults.take("stale_frame") is not None and self._previous is not None:
                self._grabbed = self._previous
                return True
            waited = 0.0
            while True:
                self._fill()
                if self._queue:
                    self._previous = self._grabbed
                    self._grabbed = self._queue.popleft()
                    return True
                next_end = self._frame_time(self._last_filled + 1) + self.exposure_s
                dt = max(next_end - self.now(), 1e-4)
                self.plant.clock.sleep(dt)
                waited += self.plant.clock.wall_s(dt)
                if waited > self.grab_timeout_s:
                    return False

    def retrieve(self, image: np.ndarray | None = None, flag: int = 0) -> tuple[bool, np.ndarray]:
        del image, flag
        if self._grabbed is None:
            return False, np.zeros((self.height, self.width, 3), np.uint8)
        t_mid = self._frame_time(self._grabbed) + 0.5 * self.exposure_s
        with self.plant.lock:
            pose = self.plant.positions_at(t_mid)
            rgb = self.render_fn(pose, self.exposure_s, self.gain_db)
        self.frames_rendered += 1
        return True, cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR)

    def read(self, image: np.ndarray | None = None) -> tuple[bool, np.ndarray]:
        if not self.grab():
            return False, np.zeros((self.height, self.width, 3), np.uint8)
        return self.retrieve(image)

    def get(self, prop: int) -> float:
        if prop == cv2.CAP_PROP_POS_MSEC:
            return -1.0 if self._grabbed is None else self._frame_time(self._grabbed) * 1000.0
        if prop == cv2.CAP_PROP_FRAME_WIDTH:
            return float(self.width)
        if prop == cv2.CAP_PROP_FRAME_HEIGHT:
            return float(self.height)
        if prop == cv2.CAP_PROP_FPS:
            return self.fps
        if prop == cv2.CAP_PROP_EXPOSURE:
            return self.exposure_s * 1e4
        if prop == cv2.CAP_PROP_GAIN:
            return self.gain_db
        if prop == cv2.CAP_PROP_AUTO_EXPOSURE:
            return self.auto_exposure
        if prop == cv2.CAP_PROP_BUFFERSIZE:
            return float(self.buffers)
        if prop == cv2.CAP_PROP_BACKEND:
            return -1.0
        return -1.0

    def set(self, prop: int, value: float) -> bool:
        if prop == cv2.CAP_PROP_EXPOSURE:
            self.exposure_s = max(float(value), 1.0) * 1e-4
        elif prop == cv2.CAP_PROP_GAIN:
            self.gain_db = float(value)
        elif prop == cv2.CAP_PROP_AUTO_EXPOSURE:
            self.auto_exposure = float(value)
        elif prop == cv2.CAP_PROP_FPS:
            self.fps = float(value)
        elif prop == cv2.CAP_PROP_BUFFERSIZE:
            self.buffers = max(1, int(value))
        elif prop in (cv2.CAP_PROP_FRAME_WIDTH, cv2.CAP_PROP_FRAME_HEIGHT, cv2.CAP_PROP_FOURCC):
            return int(value) in (self.width, self.height) or prop == cv2.CAP_PROP_FOURCC
        else:
            return False
        return True

    def getBackendName(self) -> str:
        return "SIMTWIN"

    def release(self) -> None:
        self.opened = False

"""A V4L2/UVC camera through OpenCV's ``VideoCapture``.

``source`` is a device index, a path (``/dev/video0``, opened with ``cv2.CAP_V4L2``), or
any object with the ``VideoCapture`` interface (``grab``, ``retrieve``, ``get``, ``set``,
``isOpened``, ``release``) — that is how the simulation's camera twin plugs in, since a
loopback video device cannot be created here. Nothing else differs between the two.

Conventions: exposure is written as V4L2 ``exposure_time_absolute`` (units of 100 us) after
switching ``CAP_PROP_AUTO_EXPOSURE`` to 1 (manual); gain as ``gain_db * gain_scale`` device
units. ``CAP_PROP_POS_MSEC`` is the buffer timestamp; with V4L2 it is on
``CLOCK_MONOTONIC``, so the default time base is :func:`time.monotonic` (pass the twin's
``now`` for the twin).

Stale frames: V4L2 keeps a ring of buffers that fills while nobody reads (during a move),
so :meth:`OpenCVCamera.capture` discards every frame exposed before ``not_before_s`` (by
default the moment of the call) and re-grabs, a bounded number of times.

Dropped frames: a gap of more than 1.5 frame periods between a frame and the previous one
*while streaming* (the previous frame was the newest when grabbed) counts as
``round(gap * fps) - 1`` dropped frames, in ``Frame.dropped_before`` and
``frames_dropped``.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from typing import Any

import cv2
import numpy as np

from ._errors import CommunicationError, FrameError
from ._protocols import DeviceInfo, Frame


class OpenCVCamera:
    """A :class:`~lightslab.drivers.Camera` over ``cv2.VideoCapture`` (or a look-alike)."""

    backend = "opencv"

    def __init__(
        self,
        source: int | str | Any,
        name: str = "camera",
        fps: float = 30.0,
        exposure_s: float | None = None,
        gain_db: float | None = None,
        width: int | None = None,
        height: int | None = None,
        fourcc: str | None = None,
        buffers: int = 4,
        gain_scale: float = 1.0,
        time_base: Callable[[], float] | None = None,
        max_stale: int = 32,
    ) -> None:
        self.name = name
        self.port = str(source) if isinstance(source, int | str) else type(source).__name__
        if isinstance(source, int | str):
            cap: Any = cv2.VideoCapture(source, cv2.CAP_V4L2)
        else:
            cap = source
        if not cap.isOpened():
            raise CommunicationError(name, "open_failed", f"cannot open camera {self.port}")
        self.cap = cap
        self.fps = fps
        self.gain_scale = gain_scale
        self.buffers = buffers
        self.max_stale = max_stale
        self.now: Callable[[], float] = time_base if time_base is not None else time.monotonic
        self.exposure_s = 0.0
        self.gain_db = 0.0
        self.sequence = 0
        self.frames_dropped = 0
        self.frames_flushed = 0
        self._last_ts: float | None = None
        self._last_live = False
        self.cap.set(cv2.CAP_PROP_BUFFERSIZE, buffers)
        self.configure(exposure_s, gain_db, width, height, fourcc)

    def configure(
        self, exposure_s: float | None = None, gain_db: float | None = None,
        width: int | None = None, height: int | None = None, fourcc: str | None = None,
    ) -> None:
        if fourcc is not None:
            self.cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter.fourcc(*fourcc[:4]))
        if width is not None:
            self.cap.set(cv2.CAP_PROP_FRAME_WIDTH, width)
        if height is not None:
            self.cap.set(cv2.CAP_PROP_FRAME_HEIGHT, height)
        if exposure_s is not None:
            if exposure_s <= 0:
                raise ValueError(f"{self.name}: exposure must be > 0 s, got {exposure_s}")
            self.cap.set(cv2.CAP_PROP_AUTO_EXPOSURE, 1)  # V4L2_EXPOSURE_MANUAL
            self.cap.set(cv2.CAP_PROP_EXPOSURE, exposure_s * 1e4)
        if gain_db is not None:
            self.cap.set(cv2.CAP_PROP_GAIN, gain_db * self.gain_scale)
        # Read back what the device accepted (a camera may round or refuse).
        exp = self.cap.get(cv2.CAP_PROP_EXPOSURE)
        self.exposure_s = exp * 1e-4 if exp > 0 else (exposure_s or 0.0)
        gain = self.cap.get(cv2.CAP_PROP_GAIN)
        self.gain_db = gain / self.gain_scale if gain >= 0 else (gain_db or 0.0)

    def info(self) -> DeviceInfo:
        backend = ""
        with contextlib.suppress(cv2.error, AttributeError):
            backend = str(self.cap.getBackendName())
        w = int(self.cap.get(cv2.CAP_PROP_FRAME_WIDTH))
        h = int(self.cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        return DeviceInfo(self.name, self.backend, self.port, f"{backend} {w}x{h}", "")

    def _grab(self, deadline: float) -> float:
        """Grab one frame; returns its timestamp (s, camera time base)."""
        while True:
            if self.cap.grab():
                ts = self.cap.get(cv2.CAP_PROP_POS_MSEC) / 1000.0
                return ts
            if time.monotonic() > deadline:
                raise FrameError(self.name, "no_frame", "grab failed until the timeout")

    def capture(self, not_before_s: float | None = None, timeout: float = 5.0) -> Frame:
        """A frame exposed no earlier than ``not_before_s`` (default: now)."""
        not_before = self.now() if not_before_s is None else not_before_s
        deadline = time.monotonic() + timeout
        period = 1.0 / self.fps
        for _ in range(self.max_stale + self.buffers + 1):
            ts = self._grab(deadline)
            live = self.now() - ts < 1.5 * period + self.exposure_s
            dropped = 0
            if self._last_ts is not None and ts <= self._last_ts:
                self.frames_flushed += 1  # a re-delivered old buffer
                continue
            if self._last_ts is not None and self._last_live and ts - self._last_ts > 1.5 * period:
                dropped = round((ts - self._last_ts) * self.fps) - 1
                self.frames_dropped += dropped
            self._last_ts, self._last_live = ts, live
            if ts < not_before:
                self.frames_flushed += 1  # exposed before the request: stale
                continue
            ok, image = self.cap.retrieve()
            if not ok or image is None:
                raise FrameError(self.name, "retrieve_failed", f"frame at {ts:.4f}s")
            self.sequence += 1
            return Frame(np.asarray(image), ts, self.exposure_s, self.gain_db, self.sequence,
                         dropped, {"flushed_total": float(self.frames_flushed)})
        raise FrameError(self.name, "stale_frames",
                         f"no frame newer than {not_before:.4f}s after "
                         f"{self.max_stale + self.buffers + 1} grabs")

    def close(self) -> None:
        self.cap.release()

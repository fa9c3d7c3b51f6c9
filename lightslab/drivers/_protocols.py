"""The device protocols every backend implements, and the records they return.

Units: an axis's positions, targets, ``limits`` and ``tolerance`` are in its joint's
unit, fixed by the joint's kind (:func:`~lightslab.drivers.joint_unit`): millimetres for
the linear joints (``x``, ``y``), radians for the rotary ones (``pan``, ``tilt``,
``turntable``); times in seconds. A backend converts to its device's units (ticks,
counts, GRBL's mm) with the rig file's ``scale_per_<unit>`` and ``zero_counts``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True)
class DeviceInfo:
    """What a device says it is. ``model``/``firmware`` are as the device reports them
    (``"1020"`` and ``"48"`` for an XM430-W350, ``"1.1h.20190825"`` for GRBL)."""

    name: str
    backend: str
    port: str
    model: str = ""
    firmware: str = ""


@dataclass(frozen=True)
class AxisStatus:
    """One read of an axis: ``position`` in the joint's unit (mm or rad), flags, and
    active fault codes."""

    position: float
    moving: bool
    in_position: bool
    homed: bool
    faults: tuple[str, ...] = ()


@dataclass(frozen=True)
class Frame:
    """One captured image. ``image`` is (H, W, 3) uint8 BGR (OpenCV order) or (H, W)
    for mono; ``timestamp_s`` is the device's capture time in the camera's time base;
    ``sequence`` counts frames the device produced (so gaps reveal drops);
    ``dropped_before`` is how many frames were missing just before this one."""

    image: np.ndarray
    timestamp_s: float
    exposure_s: float
    gain_db: float
    sequence: int
    dropped_before: int = 0
    metadata: dict[str, float] = field(default_factory=dict)


@runtime_checkable
class Axis(Protocol):
    """One joint, in its joint's unit (mm for ``x``/``y``, rad for ``pan``, ``tilt``,
    ``turntable``: :func:`~lightslab.drivers.joint_unit`). ``move_to`` checks ``limits``
    before sending anything
    (:class:`~lightslab.drivers.SoftLimitError`) and returns once the command is accepted;
    ``wait_settled`` blocks until in position (or raises on a fault or the timeout)."""

    name: str
    limits: tuple[float, float]
    tolerance: float

    def home(self, timeout: float = 30.0) -> None: ...

    def move_to(self, target: float) -> None: ...

    def position(self) -> float: ...

    def wait_settled(self, timeout: float = 10.0) -> float: ...

    def stop(self) -> None: ...

    def status(self) -> AxisStatus: ...

    def faults(self) -> tuple[str, ...]: ...

    def clear_faults(self) -> None: ...

    def info(self) -> DeviceInfo: ...


@runtime_checkable
class Camera(Protocol):
    """A camera. ``configure`` sets exposure (s), gain (dB) and format; ``capture``
    returns a frame exposed no earlier than ``not_before_s`` (camera time base), flushing
    stale buffered frames, and counts dropped frames."""

    name: str

    def configure(
        self, exposure_s: float | None = None, gain_db: float | None = None,
        width: int | None = None, height: int | None = None, fourcc: str | None = None,
    ) -> None: ...

    def capture(self, not_before_s: float | None = None, timeout: float = 5.0) -> Frame: ...

    def now(self) -> float: ...

    def info(self) -> DeviceInfo: ...

    def close(self) -> None: ...


@runtime_checkable
class Light(Protocol):
    """A switched light (or relay): ``set(on)`` then ``is_on()`` reads the output back."""

    name: str

    def set(self, on: bool) -> None: ...

    def is_on(self) -> bool: ...

    def info(self) -> DeviceInfo: ...


@runtime_checkable
class Interlock(Protocol):
    """An input signal (door switch, e-stop chain): ``is_closed()`` is True when safe."""

    name: str

    def is_closed(self) -> bool: ...

    def info(self) -> DeviceInfo: ...

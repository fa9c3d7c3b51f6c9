"""Open every device of a rig file and drive them together.

:class:`Rig` groups joints by bus (one Dynamixel bus, one Modbus link, one GRBL
controller per port), so a pose goes out as one GroupSyncWrite per Dynamixel bus and one
G-code line per GRBL controller. Soft limits of every joint are checked before anything
is sent. :meth:`Rig.check` reads identity, position, faults and round-trip latency from
every device and never moves anything.
"""

from __future__ import annotations

import math
import statistics
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from ._camera import OpenCVCamera
from ._dynamixel import TICKS_PER_RAD, DynamixelAxis, DynamixelBus, sync_move, sync_wait_settled
from ._errors import DeviceError, SoftLimitError
from ._grbl import GrblAxis, GrblController, grbl_move
from ._modbus import ModbusAxis, ModbusBus, ModbusInterlock, ModbusLight, ModbusRegisterMap
from ._protocols import Axis, Frame
from ._rigfile import (
    JOINTS,
    JointConfig,
    RigDevices,
    SignalConfig,
    joint_unit,
    load_rig_devices,
)

#: In-position tolerance where the rig file gives none, in the joint's unit (mm, rad).
DEFAULT_TOLERANCE = {"x": 0.1, "y": 0.1, "pan": 2e-3, "tilt": 2e-3, "turntable": 2e-3}


@dataclass
class DeviceReport:
    """One line of ``rig check``. ``position`` in ``unit`` (the joint's: mm or rad),
    ``latency_ms`` the median
    round trip of a read; ``error`` is set when the device could not be reached."""

    name: str
    backend: str
    port: str
    model: str = ""
    firmware: str = ""
    position: float | None = None
    unit: str = ""
    faults: tuple[str, ...] = ()
    latency_ms: float | None = None
    error: str = ""
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.error and not self.faults


def _register_map(j: JointConfig) -> ModbusRegisterMap:
    regs = dict(j.registers or {})
    kw: dict[str, Any] = {k: regs.get(k) for k in ("alarm_code", "model", "firmware")}
    kw.update({k: regs[k] for k in ("target", "command", "status", "actual")})
    for k, v in (j.status_bits or {}).items():
        kw[f"bit_{k}"] = v
    for k, v in (j.commands or {}).items():
        kw[f"cmd_{k}"] = v
    return ModbusRegisterMap(**kw)


class Rig:
    """Every device of a rig file, opened. ``ports`` substitutes port strings (for
    ``twin:NAME`` placeholders or overrides); ``camera_source`` replaces the camera's
    ``VideoCapture`` (the sim camera twin) and ``camera_time_base`` its clock.

    ``lenient``: a device that cannot be opened is recorded in ``open_errors`` (name ->
    backend, port, message) instead of raising, so :meth:`check` can report every device;
    otherwise the first failure raises (and closes what was opened)."""

    def __init__(
        self,
        devices: RigDevices | str,
        ports: Mapping[str, str] | None = None,
        camera_source: Any | None = None,
        camera_time_base: Callable[[], float] | None = None,
        lenient: bool = False,
    ) -> None:
        self.devices = devices if isinstance(devices, RigDevices) else load_rig_devices(devices)
        self._ports = dict(ports or {})
        self.axes: dict[str, Axis] = {}
        self.lights: dict[str, ModbusLight] = {}
        self.interlocks: dict[str, ModbusInterlock] = {}
        self.camera: OpenCVCamera | None = None
        self._dxl: dict[str, DynamixelBus] = {}
        self._modbus: dict[str, ModbusBus] = {}
        self._grbl: dict[str, GrblController] = {}
        self.lenient = lenient
        self.open_errors: dict[str, tuple[str, str, str]] = {}
        try:
            self._open(camera_source, camera_time_base)
        except BaseException:
            self.close()
            raise

    def port(self, port: str | int) -> str:
        return self._ports.get(str(port), str(port))

    def _open(self, camera_source: Any, camera_time_base: Callable[[], float] | None) -> None:
        c = self.devices.config
        grbl_axes: dict[str, dict[str, float]] = {}
        for j in c.joints.values():
            if j.backend == "grbl":
                grbl_axes.setdefault(j.port, {})[j.axis or "X"] = j.scale
        failed: dict[str, str] = {}  # rig-file port -> why it did not open

        def attempt(name: str, backend: str, port_key: str, make: Callable[[], None]) -> None:
            if port_key in failed:
                self.open_errors[name] = (backend, self.port(port_key), failed[port_key])
                return
            try:
                make()
            except DeviceError as exc:
                if not self.lenient:
                    raise
                failed[port_key] = str(exc)
                self.open_errors[name] = (backend, self.port(port_key), str(exc))

        for name in JOINTS:
            j = c.joints[name]
            port = self.port(j.port)
            tol = j.tolerance or DEFAULT_TOLERANCE[name]

            def make_axis(name: str = name, j: JointConfig = j, port: str = port,
                          tol: float = tol) -> None:
                if j.backend == "dynamixel":
                    if j.port not in self._dxl:
                        self._dxl[j.port] = DynamixelBus(port, j.baud or 57600, j.retries,
                                                         name=f"dynamixel@{port}")
                    self.axes[name] = DynamixelAxis(
                        self._dxl[j.port], int(j.id or 0), name, j.limits, tol, round(j.zero),
                        j.direction, j.scale or TICKS_PER_RAD, j.velocity or 2.0,
                        j.acceleration or 8.0)
                elif j.backend == "modbus":
                    bus = self._modbus_bus(j.port, j.baud, j.timeout_s, j.retries, j.parity)
                    self.axes[name] = ModbusAxis(bus, int(j.id or 0), name, j.limits,
                                                 j.scale * j.direction, round(j.zero), tol,
                                                 _register_map(j))
                else:
                    if j.port not in self._grbl:
                        self._grbl[j.port] = GrblController(
                            port, grbl_axes[j.port], j.baud or 115200, name=f"grbl@{port}",
                            retries=j.retries)
                    self.axes[name] = GrblAxis(self._grbl[j.port], j.axis or "X", name,
                                               j.limits, tol, j.velocity)

            attempt(name, j.backend, j.port, make_axis)
        for name, s in c.lights.items():
            def make_light(name: str = name, s: SignalConfig = s) -> None:
                bus = self._modbus_bus(s.port, s.baud, 0.3, 3, s.parity)
                self.lights[name] = ModbusLight(bus, s.id, int(s.coil or 0), name)

            attempt(name, "modbus", s.port, make_light)
        for name, s in c.interlocks.items():
            def make_interlock(name: str = name, s: SignalConfig = s) -> None:
                bus = self._modbus_bus(s.port, s.baud, 0.3, 3, s.parity)
                self.interlocks[name] = ModbusInterlock(bus, s.id, int(s.input or 0), name)

            attempt(name, "modbus", s.port, make_interlock)
        if c.camera is not None:
            cam = c.camera

            def make_camera() -> None:
                source: Any = camera_source
                if source is None:
                    p = self.port(cam.port)
                    source = int(p) if p.isdigit() else p
                self.camera = OpenCVCamera(source, "camera", cam.fps, cam.exposure_s,
                                           cam.gain_db, cam.width, cam.height, cam.fourcc,
                                           cam.buffers, cam.gain_scale, camera_time_base)

            attempt("camera", "opencv", str(cam.port), make_camera)

    def _modbus_bus(self, port: str, baud: int | None, timeout: float, retries: int,
                    parity: str = "N") -> ModbusBus:
        if port not in self._modbus:
            self._modbus[port] = ModbusBus(self.port(port), baud or 115200, timeout, retries,
                                           name=f"modbus@{self.port(port)}", parity=parity)
        return self._modbus[port]

    def close(self) -> None:
        if self.camera is not None:
            self.camera.close()
        for bus in self._modbus.values():
            bus.close()
        for bus in self._dxl.values():
            bus.close()
        for ctl in self._grbl.values():
            ctl.close()

    def __enter__(self) -> Rig:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- motion -------------------------------------------------------------------------
    def check_pose(self, pose: Mapping[str, float]) -> None:
        for name, target in pose.items():
            if name not in self.axes:
                raise SoftLimitError(name, "unknown_joint", f"joints are {', '.join(self.axes)}")
            lo, hi = self.axes[name].limits
            if not (math.isfinite(target) and lo <= target <= hi):
                raise SoftLimitError(name, "soft_limit",
                                     f"target {target:.6g} {joint_unit(name)} outside "
                                     f"[{lo:.6g}, {hi:.6g}]")

    def move_pose(self, pose: Mapping[str, float], timeout: float = 30.0) -> float:
        """Move the joints in ``pose`` (each in its unit: mm for x/y, rad for pan, tilt,
        turntable) together; returns the wall time to settle.

        Every target is checked against its soft limits before the first byte goes out."""
        self.check_pose(pose)
        t0 = time.monotonic()
        dxl_groups: dict[int, list[tuple[DynamixelAxis, float]]] = {}
        grbl_groups: dict[int, list[tuple[GrblAxis, float]]] = {}
        for name, target in pose.items():
            axis = self.axes[name]
            if isinstance(axis, DynamixelAxis):
                dxl_groups.setdefault(id(axis.bus), []).append((axis, target))
            elif isinstance(axis, GrblAxis):
                grbl_groups.setdefault(id(axis.ctl), []).append((axis, target))
            else:
                axis.move_to(target)
        for group in grbl_groups.values():
            grbl_move([a for a, _ in group], [t for _, t in group])
        for group in dxl_groups.values():
            sync_move([a for a, _ in group], [t for _, t in group])
        self.wait_pose(pose, timeout - (time.monotonic() - t0))
        return time.monotonic() - t0

    def wait_pose(self, pose: Mapping[str, float], timeout: float = 30.0) -> None:
        deadline = time.monotonic() + timeout
        dxl = [a for n in pose if isinstance(a := self.axes[n], DynamixelAxis)]
        by_bus: dict[int, list[DynamixelAxis]] = {}
        for a in dxl:
            by_bus.setdefault(id(a.bus), []).append(a)
        for group in by_bus.values():
            sync_wait_settled(group, max(0.0, deadline - time.monotonic()))
        for name in pose:
            axis = self.axes[name]
            if not isinstance(axis, DynamixelAxis):
                axis.wait_settled(max(0.0, deadline - time.monotonic()))

    def positions(self) -> dict[str, float]:
        return {name: axis.position() for name, axis in self.axes.items()}

    def home(self, timeout: float = 60.0) -> None:
        """Home every joint (GRBL controllers once for all their axes)."""
        done: set[int] = set()
        for axis in self.axes.values():
            if isinstance(axis, GrblAxis):
                if id(axis.ctl) in done:
                    continue
                done.add(id(axis.ctl))
            axis.home(timeout)

    def capture(self, not_before_s: float | None = None, timeout: float = 5.0) -> Frame:
        if self.camera is None:
            raise DeviceError("camera", "not_configured", "the rig file has no camera")
        return self.camera.capture(not_before_s, timeout)

    # -- rig check ----------------------------------------------------------------------
    def check(self, samples: int = 5) -> list[DeviceReport]:
        """Identity, position, faults and round-trip latency of every device. Read-only."""
        reports: list[DeviceReport] = []
        for name, (backend, port, message) in self.open_errors.items():
            reports.append(DeviceReport(name, backend, port, error=message,
                                        unit=joint_unit(name) if name in JOINTS else ""))
        for name, axis in self.axes.items():
            j = self.devices.joints[name]
            rep = DeviceReport(name, j.backend, self.port(j.port), unit=joint_unit(name))
            try:
                info = axis.info()
                rep.model, rep.firmware, rep.port = info.model, info.firmware, info.port
                times = []
                for _ in range(samples):
                    t0 = time.perf_counter()
                    rep.position = axis.position()
                    times.append(time.perf_counter() - t0)
                rep.latency_ms = statistics.median(times) * 1000.0
                st = axis.status()
                rep.faults = st.faults
                if isinstance(axis, GrblAxis) and not st.homed and not st.faults:
                    rep.extra["state"] = "locked until $H (home) or $X (unlock)"
            except DeviceError as exc:
                rep.error = str(exc)
            reports.append(rep)
        for name, light in self.lights.items():
            rep = DeviceReport(name, "modbus", light.info().port)
            try:
                t0 = time.perf_counter()
                rep.extra["on"] = light.is_on()
                rep.latency_ms = (time.perf_counter() - t0) * 1000.0
            except DeviceError as exc:
                rep.error = str(exc)
            reports.append(rep)
        for name, lock in self.interlocks.items():
            rep = DeviceReport(name, "modbus", lock.info().port)
            try:
                t0 = time.perf_counter()
                closed = lock.is_closed()
                rep.latency_ms = (time.perf_counter() - t0) * 1000.0
                rep.extra["closed"] = closed
                if not closed:
                    rep.faults = ("interlock_open",)
            except DeviceError as exc:
                rep.error = str(exc)
            reports.append(rep)
        if self.camera is not None:
            cam = self.camera
            rep = DeviceReport("camera", "opencv", cam.port)
            try:
                info = cam.info()
                rep.model = info.model
                t0 = time.perf_counter()
                frame = cam.capture(timeout=2.0)
                rep.latency_ms = (time.perf_counter() - t0) * 1000.0
                rep.extra.update(exposure_s=frame.exposure_s, gain_db=frame.gain_db,
                                 shape=list(frame.image.shape))
                if cam.frames_dropped:
                    rep.faults = (f"dropped_frames:{cam.frames_dropped}",)
            except DeviceError as exc:
                rep.error = str(exc)
            reports.append(rep)
        return reports

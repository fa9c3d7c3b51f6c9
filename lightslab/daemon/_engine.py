"""The engine: the only code that touches hardware (pymmcore-plus's ``PMDAEngine`` role).

:class:`Engine` is the small protocol the runner drives; :class:`RigEngine` implements it
over :class:`lightslab.drivers.Rig` (and, for a rig file with ``twin:`` ports, the
simulation's twins). Every hardware call holds one lock for a bounded time and every wait
polls in short slices, so :meth:`RigEngine.estop` gets in within one poll and a hung device
ends in a :class:`~lightslab.drivers.DeviceTimeout` naming it, never a hung daemon.

Units: joints in mm (``x``, ``y``) and rad (``pan``, ``tilt``, ``turntable``), poses and
tolerances alike; times in wall seconds except ``sim_sleep`` (the rig's time,
which on a sim rig runs ``time_scale`` times faster).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, Protocol, TypeVar

from lightslab.drivers import DeviceError, DeviceTimeout, Frame, RigDevices, load_rig_devices

from ._models import DeviceHealth
from ._rigs import open_rig_with_twins

T = TypeVar("T")

#: Joints a park move sends home (the turntable stays where it is).
PARK_POSE = {"x": 0.0, "y": 0.0, "pan": 0.0, "tilt": 0.0}


class Stopped(Exception):  # noqa: N818 (a signal, not an error)
    """The engine was e-stopped while a call waited."""


class Unsafe(Exception):  # noqa: N818 (a signal, not an error)
    """An interlock opened or a light went off during a move (the move was stopped)."""


class Engine(Protocol):
    """What the runner needs from the hardware."""

    def home(self) -> None: ...

    def prepare(self, exposure_s: float, gain_db: float) -> None: ...

    def move(self, pose: Mapping[str, float], timeout_s: float,
             tolerance: Mapping[str, float] | None = None) -> dict[str, float]:
        """Move, wait until settled; returns every joint's position read back. Raises
        :class:`Unsafe` (having stopped the move) when the rig turns unsafe meanwhile."""
        ...

    def sim_sleep(self, seconds: float) -> None: ...

    def now(self) -> float:
        """The camera's clock (s)."""
        ...

    def capture(self, not_before_s: float, timeout_s: float) -> Frame: ...

    def safe(self) -> tuple[bool, str]:
        """(True, "") when every interlock is closed and every light is on."""
        ...

    def park(self, timeout_s: float = 60.0) -> None: ...

    def estop(self) -> None: ...

    def reset(self) -> None: ...

    def health(self) -> list[DeviceHealth]: ...

    def close(self) -> None: ...


class RigEngine:
    """:class:`Engine` over a rig file's devices. ``scene`` (sim rigs) is what the twins
    show; ``call_timeout_s`` bounds each device transaction (lock wait included)."""

    def __init__(self, rig_path: str | Path, *, time_scale: float = 1.0,
                 scene: str | Path | None = None, call_timeout_s: float = 10.0,
                 poll_s: float = 0.004, guard_s: float = 0.02) -> None:
        self.rig_path = Path(rig_path)
        self.devices: RigDevices = load_rig_devices(self.rig_path)
        self.simulated = any(str(p).startswith("twin:") for p in self._ports())
        self.time_scale = float(time_scale) if self.simulated else 1.0
        self.scene = str(scene) if scene is not None else None
        self.call_timeout_s = call_timeout_s
        self.poll_s = poll_s
        self.guard_s = guard_s  # interlocks and lights are read this often during a move
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._health: dict[str, DeviceHealth] = {}
        self.rig, self.twins = open_rig_with_twins(
            self.rig_path, self.time_scale, self.scene if self.simulated else None)

    def _ports(self) -> list[str]:
        c = self.devices.config
        ports = [j.port for j in c.joints.values()]
        ports += [s.port for s in (*c.lights.values(), *c.interlocks.values())]
        if c.camera is not None:
            ports.append(str(c.camera.port))
        return ports

    # -- bounded device calls ------------------------------------------------------------
    def _call(self, device: str, fn: Callable[[], T], timeout_s: float | None = None) -> T:
        """Run one device transaction under the hardware lock; a device that holds the
        lock past the timeout is reported as hung."""
        t = self.call_timeout_s if timeout_s is None else timeout_s
        if not self._lock.acquire(timeout=t):
            raise DeviceTimeout(device, "hung", f"the hardware lock was not free within {t:g} s")
        try:
            out = fn()
        except DeviceError as exc:
            self._health[exc.device] = DeviceHealth(name=exc.device, backend="", ok=False,
                                                    detail=str(exc))
            raise
        finally:
            self._lock.release()
        return out

    def _check_stop(self) -> None:
        if self._stop.is_set():
            raise Stopped("e-stopped")

    # -- Engine ------------------------------------------------------------------------------
    def home(self) -> None:
        self._stop.clear()
        self._call("rig", lambda: self.rig.home(timeout=60.0), 90.0)
        for name, light in self.rig.lights.items():
            self._call(name, lambda light=light: light.set(True))

    def prepare(self, exposure_s: float, gain_db: float) -> None:
        cam = self.rig.camera
        if cam is None:
            raise DeviceError("camera", "not_configured", f"{self.rig_path}: the rig has no camera")
        self._call("camera", lambda: cam.configure(exposure_s=exposure_s, gain_db=gain_db))

    def move(self, pose: Mapping[str, float], timeout_s: float,
             tolerance: Mapping[str, float] | None = None) -> dict[str, float]:
        self._check_stop()
        self._call("rig", lambda: self._send(pose))
        deadline = time.monotonic() + timeout_s
        names = list(pose)
        next_guard = time.monotonic() + self.guard_s
        while True:
            self._check_stop()
            if time.monotonic() >= next_guard:
                next_guard = time.monotonic() + self.guard_s
                ok, why = self.safe()
                if not ok:  # a door opened mid-move: stop what moves, then suspend
                    for n in names:
                        self._call(n, self.rig.axes[n].stop)
                    raise Unsafe(why)
            statuses = {n: self._call(n, self.rig.axes[n].status) for n in names}
            for n, st in statuses.items():
                if st.faults:
                    raise DeviceError(n, st.faults[0], f"while moving to {pose[n]:.6g}")
            done = all(st.in_position and not st.moving for st in statuses.values())
            if done and tolerance:
                done = all(abs(statuses[n].position - pose[n]) <= tolerance[n]
                           for n in names if n in tolerance)
            if done:
                break
            if time.monotonic() > deadline:
                late = [n for n, st in statuses.items() if not st.in_position or st.moving]
                raise DeviceTimeout(",".join(late) or "rig", "settle_timeout",
                                    f"not settled within {timeout_s:g} s")
            time.sleep(self.poll_s)
        # The last poll read every moved joint once settled; only the others are read again.
        out = {n: st.position for n, st in statuses.items()}
        for n, axis in self.rig.axes.items():
            if n not in out:
                out[n] = self._call(n, axis.position)
        return out

    def _send(self, pose: Mapping[str, float]) -> None:
        # Rig.move_pose sends and then waits; the daemon waits itself (in short slices), so
        # only the sending half runs here: zero-timeout wait would raise, so send directly.
        from lightslab.drivers import DynamixelAxis, GrblAxis, grbl_move, sync_move

        self.rig.check_pose(pose)
        dxl: dict[int, list[tuple[Any, float]]] = {}
        grbl: dict[int, list[tuple[Any, float]]] = {}
        for name, target in pose.items():
            axis = self.rig.axes[name]
            if isinstance(axis, DynamixelAxis):
                dxl.setdefault(id(axis.bus), []).append((axis, target))
            elif isinstance(axis, GrblAxis):
                grbl.setdefault(id(axis.ctl), []).append((axis, target))
            else:
                self._check_stop()
                axis.move_to(target)
        # The stop flag is checked before each bus's command: estop() waits only 0.5 s
        # for this call, so behind a slow acknowledgement (here the turntable's) it stops
        # the axes first and the rest of the pose would then go out after it, unstopped
        # (test_daemon_control: the gantry moved on to the next pose after the e-stop).
        for group in grbl.values():
            self._check_stop()
            grbl_move([a for a, _ in group], [t for _, t in group])
        for group in dxl.values():
            self._check_stop()
            sync_move([a for a, _ in group], [t for _, t in group])

    def sim_sleep(self, seconds: float) -> None:
        end = time.monotonic() + seconds / self.time_scale
        while (left := end - time.monotonic()) > 0:
            self._check_stop()
            time.sleep(min(left, 0.05))

    def now(self) -> float:
        cam = self.rig.camera
        return cam.now() if cam is not None else time.monotonic()

    def capture(self, not_before_s: float, timeout_s: float) -> Frame:
        self._check_stop()
        return self._call("camera", lambda: self.rig.capture(not_before_s, timeout_s),
                          timeout_s + self.call_timeout_s)

    def safe(self) -> tuple[bool, str]:
        for name, lock in self.rig.interlocks.items():
            if not self._call(name, lock.is_closed):
                return False, f"interlock {name} open"
        for name, light in self.rig.lights.items():
            if not self._call(name, light.is_on):
                return False, f"light {name} off"
        return True, ""

    def park(self, timeout_s: float = 60.0) -> None:
        pose = {n: v for n, v in PARK_POSE.items() if n in self.rig.axes}
        self.move(pose, timeout_s)

    def estop(self) -> None:
        """Stop every axis at once (bypasses the lock's queue: a stop is sent even while a
        poll is in flight on another bus)."""
        self._stop.set()  # the scan thread's polls stop issuing calls at once
        # A transaction in flight (one poll, a few ms) finishes first, so the stop does not
        # interleave with it on a shared bus; a call stuck longer than that (a long homing
        # move, a hung device) must not delay the stop, which then goes out regardless.
        locked = self._lock.acquire(timeout=0.5)
        errors = []
        try:
            for name, axis in self.rig.axes.items():
                try:
                    axis.stop()
                except DeviceError as exc:
                    errors.append(f"{name}: {exc}")
        finally:
            if locked:
                self._lock.release()
        if errors:
            raise DeviceError("rig", "estop_incomplete", "; ".join(errors))

    def reset(self) -> None:
        """Clear faults and alarms on every axis (after an e-stop or a fault)."""
        self._stop.clear()
        for name, axis in self.rig.axes.items():
            self._call(name, axis.clear_faults)
        self._health.clear()

    def health(self) -> list[DeviceHealth]:
        out = []
        c = self.devices.config
        for name, j in c.joints.items():
            h = self._health.get(name)
            if h is None:
                # A controller-level error names the controller (GRBL: "grbl@PORT"), not
                # the axis: without this a GRBL alarm left every device shown healthy.
                ctl = getattr(self.rig.axes.get(name), "ctl", None)
                h = self._health.get(str(getattr(ctl, "name", "")))
            out.append(h.model_copy(update={"name": name, "backend": j.backend}) if h is not None else
                       DeviceHealth(name=name, backend=j.backend, ok=name in self.rig.axes))
        for name in (*c.lights, *c.interlocks):
            h = self._health.get(name)
            out.append(h or DeviceHealth(name=name, backend="modbus", ok=True))
        if c.camera is not None:
            h = self._health.get("camera")
            out.append(h or DeviceHealth(name="camera", backend="opencv", ok=True))
        return out

    def close(self) -> None:
        try:
            self.rig.close()
        finally:
            self.twins.close()

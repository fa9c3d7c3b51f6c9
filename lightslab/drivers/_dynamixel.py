"""Dynamixel X-series servos over Protocol 2.0 (dynamixel-sdk), in position mode.

Units: the servo counts position in ticks (4096 per revolution for the X series); the axis
reports radians ``= direction * (ticks - zero_ticks) / ticks_per_rad``. Profile velocity is
written in 0.229 rev/min units and profile acceleration in 214.577 rev/min^2 units
(X-series control table, ROBOTIS e-Manual).

Every transaction retries a bounded number of times on a timeout or a corrupt reply; after a
failure the driver waits ``recover_s`` and flushes the port so that a late reply cannot be
taken for the answer to the next request.
"""

from __future__ import annotations

import math
import struct
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from typing import TypeVar

import dynamixel_sdk as dxl

from ._errors import (
    CommandRejected,
    CommunicationError,
    DeviceTimeout,
    HardwareFault,
    SoftLimitError,
)
from ._protocols import AxisStatus, DeviceInfo

ADDR_MODEL_NUMBER = 0
ADDR_FIRMWARE_VERSION = 6
ADDR_OPERATING_MODE = 11
ADDR_TORQUE_ENABLE = 64
ADDR_HARDWARE_ERROR_STATUS = 70
ADDR_PROFILE_ACCELERATION = 108
ADDR_PROFILE_VELOCITY = 112
ADDR_GOAL_POSITION = 116
ADDR_MOVING = 122
ADDR_PRESENT_POSITION = 132
#: One sync read covers Moving (122) .. Present Position (132..135).
STATE_BLOCK = (ADDR_MOVING, 14)

HARDWARE_ERROR_BITS: dict[int, str] = {
    0x01: "input_voltage",
    0x04: "overheating",
    0x08: "motor_encoder",
    0x10: "electrical_shock",
    0x20: "overload",
}
STATUS_ERRORS: dict[int, str] = {
    1: "result_fail", 2: "instruction_error", 3: "crc_error", 4: "data_range_error",
    5: "data_length_error", 6: "data_limit_error", 7: "access_error",
}
RPM_PER_UNIT = 0.229
RPM2_PER_UNIT = 214.577
TICKS_PER_RAD = 4096.0 / (2.0 * math.pi)
_RETRYABLE = (dxl.COMM_RX_TIMEOUT, dxl.COMM_RX_CORRUPT, dxl.COMM_RX_FAIL, dxl.COMM_TX_FAIL)

T = TypeVar("T")


def decode_hardware_error(bits: int) -> tuple[str, ...]:
    return tuple(name for bit, name in HARDWARE_ERROR_BITS.items() if bits & bit)


class DynamixelBus:
    """One Protocol 2.0 bus (a U2D2 or similar on ``port``), shared by its servos."""

    def __init__(
        self, port: str, baud: int = 57600, retries: int = 3, recover_s: float = 0.08,
        name: str = "dynamixel",
    ) -> None:
        self.port_name = port
        self.name = name
        self.baud = baud
        self.retries = retries
        self.recover_s = recover_s
        self._lock = threading.RLock()
        self._ids: dict[str, int] = {}
        self.port = dxl.PortHandler(port)
        self.packet = dxl.PacketHandler(2.0)
        try:
            opened = self.port.openPort()
        except Exception as exc:  # pyserial raises SerialException (an OSError subclass)
            raise CommunicationError(name, "open_failed", f"{port}: {exc}") from exc
        if not opened or not self.port.setBaudRate(baud):
            raise CommunicationError(name, "open_failed", f"{port} at {baud} baud")

    def close(self) -> None:
        with self._lock:
            if self.port.is_open:
                self.port.closePort()

    # -- transactions with bounded retries ----------------------------------------------
    def _transact(self, device: str, what: str, call: Callable[[], tuple[T, int, int]],
                  check_alert: bool = True) -> T:
        """Run ``call`` (returning value, comm result, status error byte) with retries.

        A hardware alert (bit 7) raises :class:`HardwareFault` after reading the servo's
        Hardware Error Status; other status errors raise :class:`CommandRejected`."""
        last = ""
        with self._lock:
            for attempt in range(self.retries + 1):
                try:
                    value, result, error = call()
                finally:
                    self.port.is_using = False  # the SDK leaves it set when a call raises
                if result == dxl.COMM_SUCCESS and error & 0x7F == 3:  # servo saw a bad CRC
                    result = dxl.COMM_RX_CORRUPT
                if result == dxl.COMM_SUCCESS:
                    if error & 0x7F:
                        code = STATUS_ERRORS.get(error & 0x7F, f"status_error_{error & 0x7F}")
                        raise CommandRejected(device, code, what)
                    if error & 0x80 and check_alert:
                        raise HardwareFault(device, self._hardware_faults(device), what)
                    return value
                if result not in _RETRYABLE:
                    raise CommunicationError(device, "comm_error",
                                             f"{what}: {self.packet.getTxRxResult(result)}")
                last = self.packet.getTxRxResult(result)
                if attempt < self.retries:
                    time.sleep(self.recover_s)  # let a late reply arrive, then flush it
                    self.port.clearPort()
                    self.port.is_using = False
        fault = "timeout" if "no status packet" in last.lower() else "corrupt_reply"
        raise CommunicationError(device, fault, f"{what} on {self.port_name} after "
                                 f"{self.retries + 1} tries: {last}")

    def _hardware_faults(self, device: str) -> tuple[str, ...]:
        dxl_id = self._ids.get(device)
        if dxl_id is None:
            return ("hardware_alert",)
        bits = self.read(device, dxl_id, ADDR_HARDWARE_ERROR_STATUS, 1, check_alert=False)[0]
        return decode_hardware_error(bits) or ("hardware_alert",)

    def register(self, device: str, dxl_id: int) -> None:
        self._ids[device] = dxl_id

    def ping(self, device: str, dxl_id: int) -> int:
        return self._transact(device, "ping", lambda: self.packet.ping(self.port, dxl_id))

    def read(self, device: str, dxl_id: int, addr: int, length: int,
             check_alert: bool = True) -> bytes:
        def call() -> tuple[bytes, int, int]:
            data, result, error = self.packet.readTxRx(self.port, dxl_id, addr, length)
            if result == dxl.COMM_SUCCESS and len(data) != length and not error & 0x7F:
                result = dxl.COMM_RX_CORRUPT  # a short reply (e.g. a stray status packet)
            return bytes(data), result, error
        return self._transact(device, f"read @{addr}", call, check_alert)

    def write(self, device: str, dxl_id: int, addr: int, data: bytes) -> None:
        def call() -> tuple[None, int, int]:
            result, error = self.packet.writeTxRx(self.port, dxl_id, addr, len(data), list(data))
            return None, result, error
        self._transact(device, f"write @{addr}", call)

    def reboot(self, device: str, dxl_id: int) -> None:
        def call() -> tuple[None, int, int]:
            result, error = self.packet.reboot(self.port, dxl_id)
            return None, result, error
        self._transact(device, "reboot", call, check_alert=False)

    def sync_write(self, addr: int, length: int, data: Mapping[int, bytes]) -> None:
        """GroupSyncWrite: one broadcast packet, no replies (so no retries needed)."""
        with self._lock:
            group = dxl.GroupSyncWrite(self.port, self.packet, addr, length)
            for dxl_id, payload in data.items():
                group.addParam(dxl_id, list(payload))
            result = group.txPacket()
            self.port.is_using = False
            if result != dxl.COMM_SUCCESS:
                raise CommunicationError(self.name, "comm_error",
                                         f"sync write: {self.packet.getTxRxResult(result)}")

    def sync_read(self, addr: int, length: int, ids: Sequence[int]) -> dict[int, bytes]:
        """GroupSyncRead with bounded retries; returns each servo's bytes."""
        def call() -> tuple[dict[int, bytes], int, int]:
            group = dxl.GroupSyncRead(self.port, self.packet, addr, length)
            for dxl_id in ids:
                group.addParam(dxl_id)
            result = group.txRxPacket()
            out: dict[int, bytes] = {}
            if result == dxl.COMM_SUCCESS:
                for dxl_id in ids:
                    raw = group.data_dict.get(dxl_id, [])
                    if len(raw) != length:
                        return {}, dxl.COMM_RX_CORRUPT, 0
                    out[dxl_id] = bytes(raw)
            return out, result, 0
        return self._transact(self.name, f"sync read @{addr}", call)


class DynamixelAxis:
    """One X-series servo in position mode as an :class:`~lightslab.drivers.Axis`."""

    backend = "dynamixel"

    def __init__(
        self, bus: DynamixelBus, dxl_id: int, name: str, limits: tuple[float, float],
        tolerance: float = 0.005, zero_ticks: int = 2048, direction: int = 1,
        ticks_per_rad: float = TICKS_PER_RAD, velocity: float = 2.0, acceleration: float = 8.0,
    ) -> None:
        self.bus = bus
        self.id = dxl_id
        self.name = name
        self.limits = (float(limits[0]), float(limits[1]))
        self.tolerance = tolerance
        self.zero_ticks = zero_ticks
        self.direction = 1 if direction >= 0 else -1
        self.ticks_per_rad = ticks_per_rad
        self.velocity = velocity
        self.acceleration = acceleration
        self.goal: float | None = None
        self.homed = False
        bus.register(name, dxl_id)

    # -- unit conversion ----------------------------------------------------------------
    def to_ticks(self, rad: float) -> int:
        return round(self.zero_ticks + self.direction * rad * self.ticks_per_rad)

    def to_rad(self, ticks: int) -> float:
        return (ticks - self.zero_ticks) / (self.direction * self.ticks_per_rad)

    def check_limits(self, target: float) -> None:
        lo, hi = self.limits
        if not (math.isfinite(target) and lo <= target <= hi):
            raise SoftLimitError(self.name, "soft_limit",
                                 f"target {target:.6g} rad outside [{lo:.6g}, {hi:.6g}]")

    # -- Axis ---------------------------------------------------------------------------
    def info(self) -> DeviceInfo:
        model = self.bus.ping(self.name, self.id)
        firmware = self.bus.read(self.name, self.id, ADDR_FIRMWARE_VERSION, 1)[0]
        return DeviceInfo(self.name, self.backend, f"{self.bus.port_name}#{self.id}",
                          str(model), str(firmware))

    def enable(self) -> None:
        """Write the motion profile and enable torque (position mode is the default)."""
        v_units = max(1, round(self.velocity * 60.0 / (2 * math.pi) / RPM_PER_UNIT))
        a_units = max(1, round(self.acceleration * 3600.0 / (2 * math.pi) / RPM2_PER_UNIT))
        torque = self.bus.read(self.name, self.id, ADDR_TORQUE_ENABLE, 1)[0]
        if not torque:
            mode = self.bus.read(self.name, self.id, ADDR_OPERATING_MODE, 1)[0]
            if mode != 3:
                self.bus.write(self.name, self.id, ADDR_OPERATING_MODE, bytes([3]))
        self.bus.write(self.name, self.id, ADDR_PROFILE_ACCELERATION, struct.pack("<i", a_units))
        self.bus.write(self.name, self.id, ADDR_PROFILE_VELOCITY, struct.pack("<i", v_units))
        if not torque:
            self.bus.write(self.name, self.id, ADDR_TORQUE_ENABLE, b"\x01")

    def home(self, timeout: float = 30.0) -> None:
        """Absolute encoders need no search: enable and go to joint zero."""
        self.enable()
        self.move_to(0.0)
        self.wait_settled(timeout)
        self.homed = True

    def move_to(self, target: float) -> None:
        self.check_limits(target)
        torque = self.bus.read(self.name, self.id, ADDR_TORQUE_ENABLE, 1)[0]
        if not torque:
            self.enable()
        self.bus.write(self.name, self.id, ADDR_GOAL_POSITION,
                       struct.pack("<i", self.to_ticks(target)))
        self.goal = target

    def position(self) -> float:
        raw = self.bus.read(self.name, self.id, ADDR_PRESENT_POSITION, 4)
        return self.to_rad(struct.unpack("<i", raw)[0])

    def status(self) -> AxisStatus:
        raw = self.bus.read(self.name, self.id, *STATE_BLOCK)
        return self._status_from_block(raw, self.faults())

    def _status_from_block(self, raw: bytes, faults: tuple[str, ...]) -> AxisStatus:
        moving = raw[0] != 0
        pos = self.to_rad(struct.unpack_from("<i", raw, ADDR_PRESENT_POSITION - ADDR_MOVING)[0])
        in_pos = self.goal is not None and abs(pos - self.goal) <= self.tolerance and not moving
        return AxisStatus(pos, moving, in_pos, self.homed, faults)

    def faults(self) -> tuple[str, ...]:
        bits = self.bus.read(self.name, self.id, ADDR_HARDWARE_ERROR_STATUS, 1,
                             check_alert=False)[0]
        return decode_hardware_error(bits)

    def wait_settled(self, timeout: float = 10.0) -> float:
        """Poll Moving and Present Position until within ``tolerance`` of the goal."""
        t0 = time.monotonic()
        while True:
            raw = self.bus.read(self.name, self.id, *STATE_BLOCK)
            st = self._status_from_block(raw, ())
            if st.in_position or (self.goal is None and not st.moving):
                return time.monotonic() - t0
            if time.monotonic() - t0 > timeout:
                raise DeviceTimeout(self.name, "settle_timeout",
                                    f"at {st.position:.5f} rad, goal {self.goal} after {timeout}s")
            time.sleep(0.005)

    def stop(self) -> None:
        """X-series has no stop instruction: hold the present position as the goal."""
        pos = self.position()
        lo, hi = self.limits
        pos = min(max(pos, lo), hi)
        self.bus.write(self.name, self.id, ADDR_GOAL_POSITION,
                       struct.pack("<i", self.to_ticks(pos)))
        self.goal = pos

    def clear_faults(self) -> None:
        """Reboot (the only way to clear a latched hardware error), then re-enable."""
        self.bus.reboot(self.name, self.id)
        deadline = time.monotonic() + 2.0
        while True:  # the servo is silent while it boots
            try:
                self.bus.ping(self.name, self.id)
                break
            except CommunicationError:
                if time.monotonic() > deadline:
                    raise
        self.goal = None
        self.enable()


def sync_move(axes: Sequence[DynamixelAxis], targets: Sequence[float]) -> None:
    """Move several servos on one bus with a single GroupSyncWrite (limits checked first)."""
    for axis, target in zip(axes, targets, strict=True):
        axis.check_limits(target)
    bus = axes[0].bus
    for axis in axes:
        if not bus.read(axis.name, axis.id, ADDR_TORQUE_ENABLE, 1)[0]:
            axis.enable()
    bus.sync_write(ADDR_GOAL_POSITION, 4, {a.id: struct.pack("<i", a.to_ticks(t))
                                           for a, t in zip(axes, targets, strict=True)})
    for axis, target in zip(axes, targets, strict=True):
        axis.goal = target


def sync_wait_settled(axes: Sequence[DynamixelAxis], timeout: float = 10.0) -> float:
    """Wait for several servos with GroupSyncRead of Moving..Present Position."""
    bus = axes[0].bus
    t0 = time.monotonic()
    while True:
        blocks = bus.sync_read(*STATE_BLOCK, [a.id for a in axes])
        states = [a._status_from_block(blocks[a.id], ()) for a in axes]
        if all(s.in_position for s in states):
            return time.monotonic() - t0
        for axis, s in zip(axes, states, strict=True):
            # Sync read drops the status error byte: a servo that stopped short may have
            # latched a hardware error, so ask it.
            if not s.moving and not s.in_position and (faults := axis.faults()):
                raise HardwareFault(axis.name, faults, "while settling")
        if time.monotonic() - t0 > timeout:
            late = [a.name for a, s in zip(axes, states, strict=True) if not s.in_position]
            raise DeviceTimeout(",".join(late), "settle_timeout", f"after {timeout}s")
        time.sleep(0.005)

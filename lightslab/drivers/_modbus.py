"""Positioning drives, relays and inputs over Modbus (pymodbus 3 client; RTU over a serial
port, or TCP).

The register map comes from the rig file (:class:`ModbusRegisterMap`): holding registers
``target`` and ``actual`` are int32 counts in two registers, high word first; ``command``
takes the drive's command codes; ``status`` carries the in-position, alarm, homed, moving
and limit bits. Counts ``= round(position * scale) + zero_counts``, ``position`` in the
joint's unit (mm or rad).

Every request retries a bounded number of times on no reply, a corrupt reply or a "busy"
exception (codes 5 and 6); a serial link is flushed (closed and reopened) between tries, so
a late reply cannot answer the next request. Other exception codes raise
:class:`~lightslab.drivers.CommandRejected` naming the code.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pymodbus.client import ModbusSerialClient, ModbusTcpClient
from pymodbus.client.mixin import ModbusClientMixin
from pymodbus.exceptions import ModbusException

from ._errors import AlarmError, CommandRejected, CommunicationError, DeviceTimeout, SoftLimitError
from ._protocols import AxisStatus, DeviceInfo

EXCEPTION_NAMES = {
    1: "illegal_function", 2: "illegal_address", 3: "illegal_value", 4: "device_failure",
    5: "acknowledge", 6: "device_busy", 8: "memory_parity_error",
    10: "gateway_path_unavailable", 11: "gateway_no_response",
}
_RETRYABLE_EXCEPTIONS = {5, 6}
ALARM_NAMES = {1: "overload", 2: "limit_switch"}

logging.getLogger("pymodbus").setLevel(logging.CRITICAL)  # we report failures ourselves


@dataclass(frozen=True)
class ModbusRegisterMap:
    """Holding-register addresses and command codes of one drive (from the rig file)."""

    target: int = 0
    command: int = 2
    status: int = 3
    actual: int = 4
    alarm_code: int | None = 6
    model: int | None = 10
    firmware: int | None = 11
    cmd_move: int = 1
    cmd_home: int = 2
    cmd_reset: int = 4
    cmd_stop: int = 8
    bit_in_position: int = 0
    bit_alarm: int = 1
    bit_homed: int = 2
    bit_moving: int = 3
    bit_limit: int | None = 4


def _split32(value: int) -> list[int]:
    """Signed 32-bit counts -> two registers, high word first (pymodbus's INT32 layout)."""
    return ModbusClientMixin.convert_to_registers(int(value), ModbusClientMixin.DATATYPE.INT32)


def _join32(hi: int, lo: int) -> int:
    value = ModbusClientMixin.convert_from_registers([hi, lo], ModbusClientMixin.DATATYPE.INT32)
    assert isinstance(value, int)
    return value


class ModbusBus:
    """One Modbus link: ``port`` is ``tcp://HOST:PORT`` or a serial device path."""

    def __init__(
        self, port: str, baud: int = 115200, timeout: float = 0.3, retries: int = 3,
        recover_s: float = 0.05, name: str = "modbus", parity: str = "N",
    ) -> None:
        self.port_name = port
        self.name = name
        self.retries = retries
        self.recover_s = recover_s
        self._lock = threading.RLock()
        self.client: ModbusTcpClient | ModbusSerialClient
        if port.startswith("tcp://"):
            host, _, tcp_port = port[6:].rpartition(":")
            self.client = ModbusTcpClient(host, port=int(tcp_port), timeout=timeout, retries=0)
            self.serial = False
        else:
            self.client = ModbusSerialClient(port, baudrate=baud, parity=parity,
                                             timeout=timeout, retries=0)
            self.serial = True
        if not self.client.connect():
            raise CommunicationError(name, "open_failed", f"cannot connect to {port}")

    def close(self) -> None:
        with self._lock:
            self.client.close()

    def request(self, device: str, what: str, call: Callable[[], Any]) -> Any:
        """Run one client call with bounded retries; returns the (non-error) response."""
        last = ""
        with self._lock:
            for attempt in range(self.retries + 1):
                try:
                    response = call()
                except ModbusException as exc:
                    last = str(exc)
                else:
                    if not response.isError():
                        return response
                    code = int(getattr(response, "exception_code", 0))
                    name = EXCEPTION_NAMES.get(code, f"exception_{code}")
                    if code not in _RETRYABLE_EXCEPTIONS:
                        raise CommandRejected(device, f"modbus_exception_{code}",
                                              f"{name} on {what}")
                    last = name
                if attempt < self.retries:
                    time.sleep(self.recover_s)
                    if self.serial:  # drop anything late still in the line
                        self.client.close()
                        self.client.connect()
        raise CommunicationError(device, "timeout" if "No response" in last else "bad_reply",
                                 f"{what} on {self.port_name} after {self.retries + 1} "
                                 f"tries: {last}")

    def read_registers(self, device: str, unit: int, address: int, count: int) -> list[int]:
        rr = self.request(device, f"read {count} @{address}", lambda: self.client.
                          read_holding_registers(address, count=count, device_id=unit))
        if len(rr.registers) != count:
            raise CommunicationError(device, "bad_reply", f"{len(rr.registers)} registers")
        return list(rr.registers)

    def write_registers(self, device: str, unit: int, address: int, values: list[int]) -> None:
        self.request(device, f"write @{address}", lambda: self.client.write_registers(
            address, values, device_id=unit))

    def write_coil(self, device: str, unit: int, address: int, on: bool) -> None:
        self.request(device, f"write coil {address}", lambda: self.client.write_coil(
            address, on, device_id=unit))

    def read_coil(self, device: str, unit: int, address: int) -> bool:
        rr = self.request(device, f"read coil {address}", lambda: self.client.read_coils(
            address, count=1, device_id=unit))
        return bool(rr.bits[0])

    def read_input(self, device: str, unit: int, address: int) -> bool:
        rr = self.request(device, f"read input {address}", lambda: self.client.
                          read_discrete_inputs(address, count=1, device_id=unit))
        return bool(rr.bits[0])


@dataclass
class ModbusAxis:
    """A positioning drive as an :class:`~lightslab.drivers.Axis` (the joint's unit)."""

    bus: ModbusBus
    unit: int
    name: str
    limits: tuple[float, float]
    scale: float  # counts per joint unit (mm or rad)
    zero_counts: int = 0
    tolerance: float = 1e-3
    registers: ModbusRegisterMap = field(default_factory=ModbusRegisterMap)
    backend = "modbus"

    def __post_init__(self) -> None:
        self.goal: float | None = None

    def to_counts(self, value: float) -> int:
        return round(value * self.scale) + self.zero_counts

    def to_joint(self, counts: int) -> float:
        return (counts - self.zero_counts) / self.scale

    def check_limits(self, target: float) -> None:
        lo, hi = self.limits
        if not (math.isfinite(target) and lo <= target <= hi):
            raise SoftLimitError(self.name, "soft_limit",
                                 f"target {target:.6g} outside [{lo:.6g}, {hi:.6g}]")

    def info(self) -> DeviceInfo:
        r = self.registers
        model = firmware = ""
        if r.model is not None:
            model = f"0x{self.bus.read_registers(self.name, self.unit, r.model, 1)[0]:04x}"
        if r.firmware is not None:
            fw = self.bus.read_registers(self.name, self.unit, r.firmware, 1)[0]
            firmware = f"{fw >> 8}.{fw & 0xFF}"
        return DeviceInfo(self.name, self.backend, f"{self.bus.port_name}#{self.unit}",
                          model, firmware)

    def _command(self, code: int) -> None:
        self.bus.write_registers(self.name, self.unit, self.registers.command, [code])

    def _guarded(self, action: Callable[[], None]) -> None:
        """Run a motion command; a drive refusing it while in alarm gives AlarmError."""
        try:
            action()
        except CommandRejected:
            if faults := self.faults():
                raise AlarmError(self.name, faults, "drive refused the command") from None
            raise

    def move_to(self, target: float) -> None:
        self.check_limits(target)
        r = self.registers
        counts = _split32(self.to_counts(target))
        if r.command == r.target + 2:  # one atomic write of target + command
            self._guarded(lambda: self.bus.write_registers(
                self.name, self.unit, r.target, [*counts, r.cmd_move]))
        else:
            self.bus.write_registers(self.name, self.unit, r.target, counts)
            self._guarded(lambda: self._command(r.cmd_move))
        self.goal = target

    def position(self) -> float:
        hi, lo = self.bus.read_registers(self.name, self.unit, self.registers.actual, 2)
        return self.to_joint(_join32(hi, lo))

    def _raw_status(self) -> tuple[int, float, int]:
        """(status word, position in joint units, alarm code) in one read when the map allows."""
        r = self.registers
        addrs = [r.status, r.actual, r.actual + 1] + ([r.alarm_code] if r.alarm_code is not None
                                                      else [])
        lo_addr, hi_addr = min(addrs), max(addrs)
        if hi_addr - lo_addr < 16:
            regs = self.bus.read_registers(self.name, self.unit, lo_addr, hi_addr - lo_addr + 1)
            word = regs[r.status - lo_addr]
            pos = self.to_joint(_join32(regs[r.actual - lo_addr], regs[r.actual + 1 - lo_addr]))
            alarm = regs[r.alarm_code - lo_addr] if r.alarm_code is not None else 0
            return word, pos, alarm
        word = self.bus.read_registers(self.name, self.unit, r.status, 1)[0]
        alarm = (self.bus.read_registers(self.name, self.unit, r.alarm_code, 1)[0]
                 if r.alarm_code is not None else 0)
        return word, self.position(), alarm

    def _faults_from(self, word: int, alarm: int) -> tuple[str, ...]:
        r = self.registers
        faults: list[str] = []
        if word >> r.bit_alarm & 1:
            faults.append(ALARM_NAMES.get(alarm, f"alarm_{alarm}") if alarm else "alarm")
        if r.bit_limit is not None and word >> r.bit_limit & 1 and "limit_switch" not in faults:
            faults.append("limit_switch")
        return tuple(faults)

    def status(self) -> AxisStatus:
        r = self.registers
        word, pos, alarm = self._raw_status()
        in_pos = bool(word >> r.bit_in_position & 1)
        if self.goal is not None:
            in_pos = in_pos and abs(pos - self.goal) <= self.tolerance
        return AxisStatus(pos, bool(word >> r.bit_moving & 1), in_pos,
                          bool(word >> r.bit_homed & 1), self._faults_from(word, alarm))

    def faults(self) -> tuple[str, ...]:
        word, _, alarm = self._raw_status()
        return self._faults_from(word, alarm)

    def wait_settled(self, timeout: float = 10.0) -> float:
        t0 = time.monotonic()
        while True:
            st = self.status()
            if st.faults:
                raise AlarmError(self.name, st.faults, f"at {st.position:.6g}")
            if st.in_position and not st.moving:
                return time.monotonic() - t0
            if time.monotonic() - t0 > timeout:
                raise DeviceTimeout(self.name, "settle_timeout",
                                    f"at {st.position:.6g}, goal {self.goal} after {timeout}s")
            time.sleep(0.005)

    def home(self, timeout: float = 30.0) -> None:
        self._guarded(lambda: self._command(self.registers.cmd_home))
        t0 = time.monotonic()
        time.sleep(0.005)
        while True:
            st = self.status()
            if st.faults:
                raise AlarmError(self.name, st.faults, "while homing")
            if st.homed and not st.moving:
                self.goal = st.position
                return
            if time.monotonic() - t0 > timeout:
                raise DeviceTimeout(self.name, "home_timeout", f"after {timeout}s")
            time.sleep(0.005)

    def stop(self) -> None:
        self._command(self.registers.cmd_stop)
        self.goal = None

    def clear_faults(self) -> None:
        self._command(self.registers.cmd_reset)


@dataclass
class ModbusLight:
    """A light or relay on a coil; ``is_on`` reads the coil back."""

    bus: ModbusBus
    unit: int
    coil: int
    name: str
    backend = "modbus"

    def set(self, on: bool) -> None:
        self.bus.write_coil(self.name, self.unit, self.coil, on)

    def is_on(self) -> bool:
        return self.bus.read_coil(self.name, self.unit, self.coil)

    def info(self) -> DeviceInfo:
        return DeviceInfo(self.name, self.backend,
                          f"{self.bus.port_name}#{self.unit}/coil{self.coil}")


@dataclass
class ModbusInterlock:
    """An interlock on a discrete input (closed = safe)."""

    bus: ModbusBus
    unit: int
    input: int
    name: str
    backend = "modbus"

    def is_closed(self) -> bool:
        return self.bus.read_input(self.name, self.unit, self.input)

    def info(self) -> DeviceInfo:
        return DeviceInfo(self.name, self.backend,
                          f"{self.bus.port_name}#{self.unit}/input{self.input}")

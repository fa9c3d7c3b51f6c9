"""A Modbus slave twin: pymodbus's server (TCP on 127.0.0.1, or RTU over a pty) serving
positioning drives whose joints live in a :class:`MotionPlant`, and an I/O unit with
relay coils (lights) and discrete inputs (interlocks).

Register map of a drive (holding registers, per unit id, addresses from
:class:`DriveRegisters`): ``target`` (int32, two registers, high word first, in counts),
``command`` (write 1 = move to target, 2 = home, 4 = alarm reset, 8 = stop), ``status``
(bits from :class:`StatusBits`: in position, alarm, homed, moving, limit), ``actual``
(int32 counts), ``alarm_code`` (0 none, 1 overload, 2 limit switch), ``model`` and
``firmware``. Counts ``= round(position * scale) + zero_counts``, ``position`` in the
plant's unit (mm or rad).

Faults (``self.faults.inject``): ``drop``, ``late`` (``value`` s), ``garble`` (one byte
of the reply flipped: a CRC error on RTU, a mangled frame on TCP), ``exception``
(``value`` = the Modbus exception code of the next reply), ``overload`` (``target`` =
unit id: the drive stops with its alarm bit set), ``limit`` (``target`` = unit id: the
limit switch trips, alarm set).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import select
import socket
import threading
import time
from dataclasses import dataclass, field
from functools import partial

from pymodbus.client.mixin import ModbusClientMixin
from pymodbus.constants import ExcCodes
from pymodbus.framer import FramerType
from pymodbus.server import ModbusSerialServer, ModbusTcpServer
from pymodbus.simulator import DataType, SimData, SimDevice

from ._faults import FaultInjector, Pty
from ._plant import MotionPlant

CMD_MOVE, CMD_HOME, CMD_RESET, CMD_STOP = 1, 2, 4, 8
ALARM_OVERLOAD, ALARM_LIMIT = 1, 2
N_REGISTERS = 64


@dataclass(frozen=True)
class DriveRegisters:
    """Holding-register addresses of one drive."""

    target: int = 0
    command: int = 2
    status: int = 3
    actual: int = 4
    alarm_code: int = 6
    model: int = 10
    firmware: int = 11


@dataclass(frozen=True)
class StatusBits:
    """Bit numbers in the status word."""

    in_position: int = 0
    alarm: int = 1
    homed: int = 2
    moving: int = 3
    limit: int = 4


@dataclass
class ModbusDrive:
    """One emulated drive at ``unit`` driving plant joint ``joint``."""

    unit: int
    joint: str
    scale: float  # counts per plant unit (mm or rad)
    zero_counts: int = 0
    registers: DriveRegisters = field(default_factory=DriveRegisters)
    bits: StatusBits = field(default_factory=StatusBits)
    model: int = 0x5A01
    firmware: int = 0x0102


@dataclass
class ModbusIO:
    """An I/O unit: ``coils`` relays (lights) and ``inputs`` discrete inputs."""

    unit: int
    coils: int = 8
    inputs: int = 8


def default_modbus_devices() -> tuple[list[ModbusDrive], list[ModbusIO]]:
    """The map in ``configs/rigs/sim.yaml``: the turntable drive at unit 3, I/O at 10."""
    return [ModbusDrive(3, "turntable", 36000.0 / (2 * math.pi))], [ModbusIO(10)]


def free_tcp_port(host: str = "127.0.0.1") -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def _split32(value: int) -> list[int]:
    """Signed 32-bit counts -> two registers, high word first (pymodbus's INT32 layout)."""
    return ModbusClientMixin.convert_to_registers(int(value), ModbusClientMixin.DATATYPE.INT32)


def _join32(hi: int, lo: int) -> int:
    value = ModbusClientMixin.convert_from_registers([hi, lo], ModbusClientMixin.DATATYPE.INT32)
    assert isinstance(value, int)
    return value


class ModbusTwin:
    """Serve drives and I/O units until :meth:`close`.

    ``transport="tcp"``: ``address`` is ``(host, port)`` (a free port unless given).
    ``transport="rtu"``: ``path`` is a pty to open as a serial port (any baud rate); the
    twin bridges it to a second pty that pymodbus's serial server listens on.
    """

    def __init__(
        self,
        plant: MotionPlant,
        drives: list[ModbusDrive] | None = None,
        ios: list[ModbusIO] | None = None,
        transport: str = "tcp",
        host: str = "127.0.0.1",
        port: int = 0,
        faults: FaultInjector | None = None,
    ) -> None:
        if drives is None and ios is None:
            drives, ios = default_modbus_devices()
        self.plant = plant
        self.drives = {d.unit: d for d in drives or []}
        self.ios = {io.unit: io for io in ios or []}
        self.faults = faults if faults is not None else FaultInjector()
        self.transport = transport
        self.requests = 0
        self.interlock_closed = True
        self._alarm: dict[int, int] = dict.fromkeys(self.drives, 0)
        self._homing: set[int] = set()
        self._loop = asyncio.new_event_loop()
        self._server: ModbusTcpServer | ModbusSerialServer | None = None
        self._bridge: threading.Thread | None = None
        self._stop = threading.Event()
        devices = [self._device(u) for u in [*self.drives, *self.ios]]
        if transport == "tcp":
            self.address = (host, port or free_tcp_port(host))
            self.path = f"tcp://{self.address[0]}:{self.address[1]}"
            try:  # pymodbus words a busy port vaguely: find out in the others' words first
                socket.create_server(self.address).close()
            except OSError as exc:
                why = os.strerror(exc.errno).lower() if exc.errno else str(exc)
                raise OSError(f"Modbus twin cannot listen on {self.path}: {why}") from None
            make = partial(ModbusTcpServer, devices, address=self.address,
                           framer=FramerType.SOCKET, trace_packet=self._trace)
        elif transport == "rtu":
            self._server_pty, self._client_pty = Pty(), Pty()
            self.path = self._client_pty.path
            self.address = ("", 0)
            make = partial(ModbusSerialServer, devices, port=self._server_pty.path,
                           framer=FramerType.RTU, baudrate=115200, trace_packet=self._trace)
            self._bridge = threading.Thread(target=self._pump, name="modbus-rtu-bridge",
                                            daemon=True)
        else:
            raise ValueError(f"transport must be 'tcp' or 'rtu', got {transport!r}")
        ready = threading.Event()
        self._start_error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, args=(make, ready),
                                        name="modbus-twin", daemon=True)
        self._thread.start()
        if not ready.wait(5.0):
            raise RuntimeError("Modbus twin did not start within 5 s")
        if self._start_error is not None:  # reported here, not as the thread's traceback
            raise OSError(f"Modbus twin did not start on {self.path}: "
                          f"{self._start_error}") from self._start_error
        if self._bridge is not None:
            self._bridge.start()

    def __enter__(self) -> ModbusTwin:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._stop.set()
        if self._server is not None and self._loop.is_running():
            fut = asyncio.run_coroutine_threadsafe(self._server.shutdown(), self._loop)
            with contextlib.suppress(Exception):  # shutting down: nothing to report
                fut.result(timeout=2.0)
            self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(timeout=2.0)
        if self._bridge is not None:
            self._bridge.join(timeout=2.0)
            self._server_pty.close()
            self._client_pty.close()

    # -- server plumbing ----------------------------------------------------------------
    def _run(self, make: partial, ready: threading.Event) -> None:
        asyncio.set_event_loop(self._loop)

        async def start() -> None:
            server = make()
            self._server = server
            await server.serve_forever(background=True)

        try:
            self._loop.run_until_complete(start())
        except Exception as exc:  # reported by __init__, not as a thread's traceback
            self._start_error = exc
            self._server = None
            return
        finally:
            ready.set()
        self._loop.run_forever()

    def _pump(self) -> None:
        """Copy bytes between the client's pty and the server's (a null-modem cable)."""
        a, b = self._client_pty.master_fd, self._server_pty.master_fd
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([a, b], [], [], 0.05)
                for fd in ready:
                    data = os.read(fd, 4096)
                    os.write(b if fd == a else a, data)
            except OSError:
                return

    def _device(self, unit: int) -> SimDevice:
        regs = [SimData(0, count=N_REGISTERS, values=0, datatype=DataType.REGISTERS)]
        bits = [SimData(0, count=16, values=False, datatype=DataType.BITS)]
        return SimDevice(unit, simdata=(bits, bits, regs, regs),
                         action=partial(self._action, unit))

    def _trace(self, sending: bool, data: bytes) -> bytes:
        if not sending:
            self.requests += 1
            return data
        if self.faults.take("drop") is not None:
            return b""
        if (late := self.faults.take("late")) is not None:
            time.sleep(late.value if late.value is not None else 0.5)
        if self.faults.take("garble") is not None and len(data) > 4:
            if self.transport == "rtu":  # the CRC no longer matches
                data = data[:-1] + bytes([data[-1] ^ 0xA5])
            else:  # TCP checksums guard the payload: corrupt the MBAP protocol id
                data = data[:2] + b"\xde\xad" + data[4:]
        return data

    # -- device behaviour ---------------------------------------------------------------
    async def _action(
        self, unit: int, function_code: int, start_address: int, address: int, count: int,
        registers: list[int], set_values: list[int] | list[bool] | None,
    ) -> ExcCodes | None:
        if (exc := self.faults.take("exception")) is not None:
            return ExcCodes(int(exc.value or ExcCodes.DEVICE_FAILURE))
        del start_address
        if unit in self.ios:
            if function_code == 2:  # discrete inputs: bit 0 is the interlock
                registers[0] = (registers[0] & ~1) | (1 if self.interlock_closed else 0)
            return None
        drive = self.drives[unit]
        for kind, code in (("overload", ALARM_OVERLOAD), ("limit", ALARM_LIMIT)):
            if self.faults.take(kind, unit) is not None:
                if code == ALARM_LIMIT:
                    self.plant.trip_limit(drive.joint)
                else:
                    self.plant.stop(drive.joint)
                self._alarm[unit] = code
        if set_values is not None and function_code in (6, 16):
            view = list(registers)
            view[address:address + len(set_values)] = [int(v) for v in set_values]
            r = drive.registers
            if address <= r.command < address + len(set_values):
                err = self._command(drive, view[r.command], _join32(view[r.target],
                                                                    view[r.target + 1]))
                if err is not None:
                    return err
        self._refresh(drive, registers)
        return None

    def _command(self, drive: ModbusDrive, command: int, target_counts: int) -> ExcCodes | None:
        joint = drive.joint
        if command & CMD_RESET:
            self._alarm[drive.unit] = 0
            self.plant.clear_limit(joint)
        if command & CMD_STOP:
            self.plant.stop(joint)
        if command & (CMD_MOVE | CMD_HOME) and self._alarm[drive.unit]:
            return ExcCodes.DEVICE_FAILURE  # drives refuse motion while in alarm
        if command & CMD_HOME:
            self.plant.set_homed(joint, False)
            self.plant.home(joint)
            self._homing.add(drive.unit)
        elif command & CMD_MOVE:
            self.plant.move(joint, (target_counts - drive.zero_counts) / drive.scale)
        return None

    def _refresh(self, drive: ModbusDrive, registers: list[int]) -> None:
        joint, r, b = drive.joint, drive.registers, drive.bits
        pos = self.plant.position(joint)
        moving = self.plant.is_moving(joint)
        if self.plant.limit_tripped(joint) and not self._alarm[drive.unit]:
            self._alarm[drive.unit] = ALARM_LIMIT
        if drive.unit in self._homing and not moving:
            self._homing.discard(drive.unit)
        homed = self.plant.homed(joint) and drive.unit not in self._homing
        counts = round(pos * drive.scale) + drive.zero_counts
        target = _join32(registers[r.target], registers[r.target + 1])
        alarm = self._alarm[drive.unit]
        status = 0
        if not moving and abs(counts - target) <= 1 and not alarm:
            status |= 1 << b.in_position
        if alarm:
            status |= 1 << b.alarm
        if homed:
            status |= 1 << b.homed
        if moving:
            status |= 1 << b.moving
        if self.plant.limit_tripped(joint):
            status |= 1 << b.limit
        registers[r.status] = status
        registers[r.actual:r.actual + 2] = _split32(counts)
        registers[r.alarm_code] = alarm
        registers[r.model] = drive.model
        registers[r.firmware] = drive.firmware

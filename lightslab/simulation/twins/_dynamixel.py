"""A Dynamixel Protocol 2.0 bus emulator on a pty: X-series servos (XM430-W350 by default)
whose joints live in a :class:`MotionPlant`.

Wire format (ROBOTIS e-Manual, Protocol 2.0): instruction packets
``FF FF FD 00 ID LEN_L LEN_H INST PARAM... CRC_L CRC_H`` and status packets with
``INST = 0x55`` and an error byte (bit 7 = hardware alert); CRC-16 (polynomial 0x8005)
over the whole stuffed packet; byte stuffing inserts ``FD`` after any ``FF FF FD`` in the
instruction/parameter bytes. Implemented instructions: ping (0x01, broadcast too), read
(0x02), write (0x03), reboot (0x08), sync read (0x82), sync write (0x83).

Units on the servo: position ticks (4096 per revolution; joint radians
``= direction * (ticks - zero_ticks) / ticks_per_rad``), profile velocity in 0.229 rev/min,
profile acceleration in 214.577 rev/min^2.

Faults (``self.faults.inject(kind, target=servo id)``): ``drop``, ``late`` (``value`` wall
seconds), ``garble`` (CRC flipped), ``overload`` (hardware error bit 5), ``overheat``
(bit 2, temperature 80 C). A hardware error disables torque and stops the joint until a
reboot, as on a real servo with the default Shutdown setting.
"""

from __future__ import annotations

import math
import os
import select
import struct
import threading
import time
from dataclasses import dataclass

from ._faults import FaultInjector, Pty
from ._plant import MotionPlant

# X-series control table (e-Manual, XM430-W350).
ADDR_MODEL_NUMBER = 0
ADDR_FIRMWARE_VERSION = 6
ADDR_ID = 7
ADDR_BAUD_RATE = 8
ADDR_RETURN_DELAY = 9
ADDR_OPERATING_MODE = 11
ADDR_TEMPERATURE_LIMIT = 31
ADDR_MAX_POSITION_LIMIT = 48
ADDR_MIN_POSITION_LIMIT = 52
ADDR_SHUTDOWN = 63
ADDR_TORQUE_ENABLE = 64
ADDR_STATUS_RETURN_LEVEL = 68
ADDR_HARDWARE_ERROR_STATUS = 70
ADDR_PROFILE_ACCELERATION = 108
ADDR_PROFILE_VELOCITY = 112
ADDR_GOAL_POSITION = 116
ADDR_REALTIME_TICK = 120
ADDR_MOVING = 122
ADDR_MOVING_STATUS = 123
ADDR_PRESENT_CURRENT = 126
ADDR_PRESENT_VELOCITY = 128
ADDR_PRESENT_POSITION = 132
ADDR_PRESENT_INPUT_VOLTAGE = 144
ADDR_PRESENT_TEMPERATURE = 146
TABLE_SIZE = 256

HW_INPUT_VOLTAGE = 0x01
HW_OVERHEATING = 0x04
HW_ENCODER = 0x08
HW_ELECTRICAL_SHOCK = 0x10
HW_OVERLOAD = 0x20

ERR_RESULT_FAIL = 1
ERR_INSTRUCTION = 2
ERR_CRC = 3
ERR_DATA_RANGE = 4
ERR_DATA_LENGTH = 5
ERR_DATA_LIMIT = 6
ERR_ACCESS = 7
ERR_ALERT = 0x80

BAUD_CODES = {0: 9600, 1: 57600, 2: 115200, 3: 1_000_000, 4: 2_000_000}
RPM_PER_UNIT = 0.229
RPM2_PER_UNIT = 214.577
TICKS_PER_RAD = 4096.0 / (2.0 * math.pi)


def _crc_table() -> tuple[int, ...]:
    # Plain ints: indexing a numpy table from the per-byte loop costs several times more,
    # and the twin runs in the daemon's process, on the scan's interpreter lock.
    table = []
    for i in range(256):
        crc = i << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return tuple(table)


_CRC_TABLE = _crc_table()


def crc16(data: bytes | bytearray) -> int:
    """Dynamixel Protocol 2.0 CRC-16 (poly 0x8005, init 0, not reflected)."""
    crc = 0
    table = _CRC_TABLE
    for byte in data:
        crc = ((crc << 8) ^ table[((crc >> 8) ^ byte) & 0xFF]) & 0xFFFF
    return crc


def stuff(body: bytes) -> bytes:
    """Insert ``FD`` after every ``FF FF FD`` in ``body`` (instruction + parameters)."""
    out = bytearray()
    for byte in body:
        out.append(byte)
        if byte == 0xFD and len(out) >= 3 and out[-3] == 0xFF and out[-2] == 0xFF:
            out.append(0xFD)
    return bytes(out)


def unstuff(body: bytes) -> bytes:
    out = bytearray()
    i = 0
    while i < len(body):
        out.append(body[i])
        if body[i] == 0xFD and len(out) >= 3 and out[-3] == 0xFF and out[-2] == 0xFF \
                and i + 1 < len(body) and body[i + 1] == 0xFD:
            i += 1  # skip the stuffing byte
        i += 1
    return bytes(out)


def status_packet(dxl_id: int, error: int, params: bytes = b"") -> bytes:
    body = stuff(bytes([0x55, error]) + params)
    head = bytes([0xFF, 0xFF, 0xFD, 0x00, dxl_id]) + struct.pack("<H", len(body) + 2)
    packet = head + body
    return packet + struct.pack("<H", crc16(packet))


@dataclass
class DynamixelServo:
    """One emulated servo: bus ``id``, the plant ``joint`` it drives, and its mounting
    (``zero_ticks`` at joint zero, ``direction`` +-1, ``ticks_per_rad``)."""

    id: int
    joint: str
    zero_ticks: int = 2048
    direction: int = 1
    ticks_per_rad: float = TICKS_PER_RAD
    model_number: int = 1020  # XM430-W350
    firmware: int = 48


class _ServoState:
    def __init__(self, servo: DynamixelServo) -> None:
        self.servo = servo
        self.table = bytearray(TABLE_SIZE)
        self.reset()

    def reset(self) -> None:
        """Power-on / reboot defaults of the RAM and the EEPROM we model."""
        t = self.table
        t[:] = bytes(TABLE_SIZE)
        struct.pack_into("<H", t, ADDR_MODEL_NUMBER, self.servo.model_number)
        t[ADDR_FIRMWARE_VERSION] = self.servo.firmware
        t[ADDR_ID] = self.servo.id
        t[ADDR_BAUD_RATE] = 1
        t[ADDR_RETURN_DELAY] = 250
        t[ADDR_OPERATING_MODE] = 3  # position control
        t[ADDR_TEMPERATURE_LIMIT] = 80
        struct.pack_into("<i", t, ADDR_MAX_POSITION_LIMIT, 4095)
        struct.pack_into("<i", t, ADDR_MIN_POSITION_LIMIT, 0)
        t[ADDR_SHUTDOWN] = HW_OVERLOAD | HW_ELECTRICAL_SHOCK | HW_OVERHEATING
        t[ADDR_STATUS_RETURN_LEVEL] = 2
        self.temperature = 35
        self.current = 0

    @property
    def hardware_error(self) -> int:
        return self.table[ADDR_HARDWARE_ERROR_STATUS]

    def u32(self, addr: int) -> int:
        return struct.unpack_from("<i", self.table, addr)[0]


class DynamixelTwin:
    """Serve X-series servos on a pty until :meth:`close`. ``path`` is the port to open
    (with dynamixel-sdk's ``PortHandler`` at any standard baud rate; a pty ignores it)."""

    def __init__(
        self,
        plant: MotionPlant,
        servos: list[DynamixelServo] | None = None,
        faults: FaultInjector | None = None,
    ) -> None:
        self.plant = plant
        servos = servos if servos is not None else [DynamixelServo(1, "pan"),
                                                    DynamixelServo(2, "tilt")]
        self.servos = {s.id: _ServoState(s) for s in servos}
        self.faults = faults if faults is not None else FaultInjector()
        self.requests = 0
        self._pty = Pty()
        self.path = self._pty.path
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="dynamixel-twin", daemon=True)
        self._thread.start()

    def __enter__(self) -> DynamixelTwin:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._pty.close()

    # -- serving ------------------------------------------------------------------------
    def _serve(self) -> None:
        buf = bytearray()
        fd = self._pty.master_fd
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([fd], [], [], 0.05)
                if not ready:
                    continue
                buf += os.read(fd, 4096)
            except OSError:
                return
            while True:
                packet = self._take_packet(buf)
                if packet is None:
                    break
                self._handle(packet)

    @staticmethod
    def _take_packet(buf: bytearray) -> bytes | None:
        """Cut one complete (still stuffed) packet off the front of ``buf``."""
        start = buf.find(b"\xff\xff\xfd\x00")
        if start < 0:
            del buf[:-3]
            return None
        del buf[:start]
        if len(buf) < 7:
            return None
        total = 7 + struct.unpack_from("<H", buf, 5)[0]
        if total > 1024:  # not a packet: resynchronise on the next header
            del buf[:4]
            return None
        if len(buf) < total:
            return None
        packet = bytes(buf[:total])
        del buf[:total]
        return packet

    def _send(self, replies: list[bytes], target: int) -> None:
        for reply in replies:
            if self.faults.take("drop", target) is not None:
                continue
            if (late := self.faults.take("late", target)) is not None:
                time.sleep(late.value if late.value is not None else 0.2)
            if self.faults.take("garble", target) is not None:
                reply = reply[:-1] + bytes([reply[-1] ^ 0x5A])
            try:
                os.write(self._pty.master_fd, reply)
            except OSError:
                return

    def _handle(self, packet: bytes) -> None:
        self.requests += 1
        dxl_id = packet[4]
        crc_ok = crc16(packet[:-2]) == struct.unpack_from("<H", packet, len(packet) - 2)[0]
        body = unstuff(packet[7:-2])
        if not body:
            return
        inst, params = body[0], body[1:]
        if dxl_id != 0xFE and dxl_id not in self.servos:
            return  # another device's packet: stay silent, as on a shared bus
        if not crc_ok:
            if dxl_id in self.servos:
                self._send([status_packet(dxl_id, ERR_CRC)], dxl_id)
            return
        self._apply_faults()
        if inst == 0x01:
            ids = sorted(self.servos) if dxl_id == 0xFE else [dxl_id]
            self._send([self._ping_reply(i) for i in ids], ids[0] if ids else 0)
        elif inst == 0x02 and dxl_id in self.servos:
            addr, length = struct.unpack_from("<HH", params)
            self._send([self._read_reply(dxl_id, addr, length)], dxl_id)
        elif inst == 0x03 and dxl_id in self.servos:
            addr = struct.unpack_from("<H", params)[0]
            err = self._write(dxl_id, addr, params[2:])
            self._send([status_packet(dxl_id, err | self._alert(dxl_id))], dxl_id)
        elif inst == 0x08 and dxl_id in self.servos:
            self._send([status_packet(dxl_id, 0)], dxl_id)
            self._reboot(dxl_id)
        elif inst == 0x82:
            addr, length = struct.unpack_from("<HH", params)
            ids = [i for i in params[4:] if i in self.servos]
            self._send([self._read_reply(i, addr, length) for i in ids], ids[0] if ids else 0)
        elif inst == 0x83:
            addr, length = struct.unpack_from("<HH", params)
            data = params[4:]
            for k in range(0, len(data) - length, length + 1):
                if data[k] in self.servos:
                    self._write(data[k], addr, data[k + 1:k + 1 + length])
        elif dxl_id in self.servos:
            self._send([status_packet(dxl_id, ERR_INSTRUCTION | self._alert(dxl_id))], dxl_id)

    # -- servo behaviour ----------------------------------------------------------------
    def _alert(self, dxl_id: int) -> int:
        return ERR_ALERT if self.servos[dxl_id].hardware_error else 0

    def _apply_faults(self) -> None:
        """Persistent faults armed by ``inject``: they latch in hardware error status."""
        for dxl_id, st in self.servos.items():
            for kind, bit in (("overload", HW_OVERLOAD), ("overheat", HW_OVERHEATING)):
                if self.faults.take(kind, dxl_id) is not None:
                    st.table[ADDR_HARDWARE_ERROR_STATUS] |= bit
                    if bit == HW_OVERHEATING:
                        st.temperature = 80
                    else:
                        st.current = 1193
                    if st.table[ADDR_SHUTDOWN] & bit:
                        st.table[ADDR_TORQUE_ENABLE] = 0
                        self.plant.stop(st.servo.joint)

    def _ping_reply(self, dxl_id: int) -> bytes:
        st = self.servos[dxl_id]
        params = struct.pack("<HB", st.servo.model_number, st.servo.firmware)
        return status_packet(dxl_id, self._alert(dxl_id), params)

    def _ticks(self, st: _ServoState, rad: float) -> int:
        s = st.servo
        return round(s.zero_ticks + s.direction * rad * s.ticks_per_rad)

    def _refresh(self, st: _ServoState) -> None:
        """Write the live registers from the plant."""
        joint = st.servo.joint
        t = st.table
        rad = self.plant.position(joint)
        vel = self.plant.velocity(joint) * st.servo.direction
        moving = self.plant.is_moving(joint)
        struct.pack_into("<i", t, ADDR_PRESENT_POSITION, self._ticks(st, rad))
        rpm = vel * 60.0 / (2.0 * math.pi)
        struct.pack_into("<i", t, ADDR_PRESENT_VELOCITY, round(rpm / RPM_PER_UNIT))
        t[ADDR_MOVING] = 1 if moving else 0
        in_pos = abs(st.u32(ADDR_GOAL_POSITION) - self._ticks(st, rad)) <= 1
        t[ADDR_MOVING_STATUS] = (0x01 if in_pos and not moving else 0) | (0x02 if moving else 0)
        struct.pack_into("<h", t, ADDR_PRESENT_CURRENT, st.current)
        struct.pack_into("<H", t, ADDR_PRESENT_INPUT_VOLTAGE, 120)
        struct.pack_into("<H", t, ADDR_REALTIME_TICK, int(self.plant.clock.now() * 1000) % 32768)
        t[ADDR_PRESENT_TEMPERATURE] = st.temperature

    def _read_reply(self, dxl_id: int, addr: int, length: int) -> bytes:
        st = self.servos[dxl_id]
        if addr + length > TABLE_SIZE or length == 0:
            return status_packet(dxl_id, ERR_ACCESS | self._alert(dxl_id))
        self._refresh(st)
        return status_packet(dxl_id, self._alert(dxl_id), bytes(st.table[addr:addr + length]))

    def _write(self, dxl_id: int, addr: int, data: bytes) -> int:
        """Apply a write; returns the status error number (0 = fine)."""
        st = self.servos[dxl_id]
        t = st.table
        if not data or addr + len(data) > TABLE_SIZE:
            return ERR_DATA_LENGTH
        torque_on = t[ADDR_TORQUE_ENABLE] == 1
        if addr < ADDR_TORQUE_ENABLE and torque_on:
            return ERR_ACCESS  # EEPROM is locked while torque is on
        if addr <= ADDR_HARDWARE_ERROR_STATUS < addr + len(data) or addr < ADDR_ID:
            return ERR_ACCESS  # read-only
        goal_written = addr <= ADDR_GOAL_POSITION < addr + len(data)
        if goal_written:
            goal = struct.unpack_from("<i", data, ADDR_GOAL_POSITION - addr)[0]
            lo, hi = st.u32(ADDR_MIN_POSITION_LIMIT), st.u32(ADDR_MAX_POSITION_LIMIT)
            if not lo <= goal <= hi:
                return ERR_DATA_LIMIT
        if addr <= ADDR_TORQUE_ENABLE < addr + len(data):
            want = data[ADDR_TORQUE_ENABLE - addr]
            if want == 1 and st.hardware_error:
                return ERR_RESULT_FAIL  # cannot re-enable until a reboot
            if want == 1 and not torque_on:
                self._refresh(st)  # hold where it stands
                struct.pack_into("<i", t, ADDR_GOAL_POSITION, st.u32(ADDR_PRESENT_POSITION))
            if want == 0 and torque_on:
                self.plant.stop(st.servo.joint)
        t[addr:addr + len(data)] = data
        if goal_written and t[ADDR_TORQUE_ENABLE] == 1:
            s = st.servo
            goal = st.u32(ADDR_GOAL_POSITION)
            target = (goal - s.zero_ticks) / (s.direction * s.ticks_per_rad)
            v_units = st.u32(ADDR_PROFILE_VELOCITY)
            a_units = st.u32(ADDR_PROFILE_ACCELERATION)
            v = v_units * RPM_PER_UNIT * 2 * math.pi / 60.0 if v_units > 0 else None
            a = a_units * RPM2_PER_UNIT * 2 * math.pi / 3600.0 if a_units > 0 else None
            self.plant.move(s.joint, target, v, a)
        return 0

    def _reboot(self, dxl_id: int) -> None:
        st = self.servos[dxl_id]
        self.plant.stop(st.servo.joint)
        st.reset()

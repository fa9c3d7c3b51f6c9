"""A GRBL 1.1 motion controller over a serial port (pyserial).

Streaming uses GRBL's character-counting protocol: the driver keeps the byte count of every
line sent but not yet answered, and never lets it exceed the controller's 128-byte RX
buffer. Real-time bytes (``?``, ``!``, ``~``, ``0x18``, ``0x85``) bypass the buffer. A reader
thread parses every line: ``ok`` / ``error:n`` answer the oldest pending line, ``ALARM:n``
latches an alarm, ``<...>`` is a status report.

Units: axis positions are in the joint's unit (mm, or rad for a rotary axis); each
axis's ``scale`` gives wire units (mm or degrees) per joint unit (1.0 for a gantry axis in
mm). Feeds are sent in wire units per minute.

Moves are absolute (``G90``), so a move whose ``ok`` was lost can be re-sent safely: after
an answer times out the driver re-synchronises its character count from the status report's
``Bf:`` field and retries, a bounded number of times.
"""

from __future__ import annotations

import math
import re
import threading
import time
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import serial

from ._errors import AlarmError, CommandRejected, CommunicationError, DeviceTimeout, SoftLimitError
from ._protocols import AxisStatus, DeviceInfo

RX_BUFFER = 128
ALARM_NAMES = {
    1: "hard_limit", 2: "soft_limit", 3: "abort_during_cycle", 4: "probe_fail_initial",
    5: "probe_fail_contact", 6: "homing_fail_reset", 7: "homing_fail_door",
    8: "homing_fail_pulloff", 9: "homing_fail_approach",
}
ERROR_NAMES = {
    1: "expected_command_letter", 2: "bad_number_format", 3: "invalid_statement",
    8: "not_idle", 9: "gcode_lock", 15: "travel_exceeded", 20: "unsupported_command",
    22: "undefined_feed_rate",
}
_STATUS = re.compile(r"^<([A-Za-z]+)(?::(\d))?\|(.*)>$")


@dataclass(frozen=True)
class GrblStatus:
    """A parsed ``?`` report: ``state`` (Idle, Run, Hold, Jog, Alarm, Door, Check, Home,
    Sleep), ``sub`` (Hold:0/1 etc.), machine position in wire units, feed, buffer state
    (planner blocks free, RX bytes free; -1 when not reported) and active limit pins."""

    state: str
    sub: int | None
    mpos: tuple[float, ...]
    feed: float
    blocks_free: int = -1
    rx_free: int = -1
    pins: str = ""


def parse_status(line: str) -> GrblStatus:
    """Parse ``<Idle|MPos:0.000,0.000,0.000|FS:0,0>`` (also ``WPos``/``F:``/``Bf:``/``Pn:``).

    Raises ``ValueError`` on anything else."""
    m = _STATUS.match(line.strip())
    if not m:
        raise ValueError(f"not a GRBL status report: {line!r}")
    state, sub, rest = m.group(1), m.group(2), m.group(3)
    mpos: tuple[float, ...] = ()
    feed, blocks, rx, pins = 0.0, -1, -1, ""
    for part in rest.split("|"):
        key, _, value = part.partition(":")
        if key in ("MPos", "WPos"):
            mpos = tuple(float(v) for v in value.split(","))
        elif key in ("FS", "F"):
            feed = float(value.split(",")[0])
        elif key == "Bf":
            b, r = value.split(",")
            blocks, rx = int(b), int(r)
        elif key == "Pn":
            pins = value
    if not mpos:
        raise ValueError(f"GRBL status report without a position: {line!r}")
    return GrblStatus(state, int(sub) if sub is not None else None, mpos, feed, blocks, rx, pins)


@dataclass
class _Pending:
    line: str
    length: int
    done: threading.Event = field(default_factory=threading.Event)
    reply: str = ""
    info: list[str] = field(default_factory=list)


class GrblController:
    """One GRBL controller. ``axes`` maps axis letters (``X``, ``Y``, ``Z``) to their
    ``scale``, wire units per joint unit (mm per mm: 1.0)."""

    backend = "grbl"

    def __init__(
        self, port: str, axes: Mapping[str, float], baud: int = 115200, name: str = "grbl",
        timeout: float = 1.0, retries: int = 3,
    ) -> None:
        self.port_name = port
        self.name = name
        self.scales = dict(axes)
        self.timeout = timeout
        self.retries = retries
        try:
            self.serial = serial.Serial(port, baudrate=baud, timeout=0.02)
        except (serial.SerialException, OSError) as exc:
            raise CommunicationError(name, "open_failed", f"{port}: {exc}") from exc
        self._lock = threading.RLock()  # one command conversation at a time
        self._state_lock = threading.Lock()
        self._pending: deque[_Pending] = deque()
        self._status: GrblStatus | None = None
        self._status_event = threading.Event()
        self._status_seq = 0
        self.alarm: int | None = None
        self.banner = ""
        self._banner_event = threading.Event()
        self.garbled_lines = 0
        self.max_in_flight = 0
        self.version = ""
        self._closing = False
        self._reader = threading.Thread(target=self._read_loop, name=f"grbl-{name}", daemon=True)
        self._reader.start()

    def close(self) -> None:
        self._closing = True
        self._reader.join(timeout=1.0)
        self.serial.close()

    # -- reader -------------------------------------------------------------------------
    def _read_loop(self) -> None:
        buf = b""
        while not self._closing:
            try:
                chunk = self.serial.read(max(1, self.serial.in_waiting))
            except (serial.SerialException, OSError, TypeError):
                return
            if not chunk:
                continue
            buf += chunk
            while b"\n" in buf:
                raw, buf = buf.split(b"\n", 1)
                self._dispatch(raw.decode("ascii", "replace").strip())

    def _dispatch(self, line: str) -> None:
        if not line:
            return
        with self._state_lock:
            if line == "ok" or line.startswith("error:"):
                if self._pending:
                    p = self._pending.popleft()
                    p.reply = line
                    p.done.set()
            elif line.startswith("<"):
                try:
                    self._status = parse_status(line)
                except ValueError:
                    self.garbled_lines += 1
                    return
                self._status_seq += 1
                self._status_event.set()
            elif line.startswith("ALARM:"):
                try:
                    self.alarm = int(line[6:])
                except ValueError:
                    self.garbled_lines += 1
            elif line.startswith("Grbl "):
                self.banner = line
                for p in self._pending:  # a reset empties GRBL's buffers: nothing will answer
                    p.reply = "reset"
                    p.done.set()
                self._pending.clear()
                self._banner_event.set()
            elif line.startswith("[") or line.startswith("$"):
                if line.startswith("[VER:"):
                    self.version = line[5:].split(":")[0]
                if self._pending:
                    self._pending[0].info.append(line)
            else:
                self.garbled_lines += 1

    # -- low level ----------------------------------------------------------------------
    def _in_flight(self) -> int:
        with self._state_lock:
            return sum(p.length for p in self._pending)

    def realtime(self, byte: bytes) -> None:
        """Send a real-time command byte (not counted against the RX buffer)."""
        self.serial.write(byte)

    def send(self, line: str, timeout: float | None = None) -> _Pending:
        """Queue one line under character counting; returns its pending record (wait on
        ``done``). Blocks while the RX buffer is full."""
        data = (line.strip() + "\n").encode("ascii")
        if len(data) > RX_BUFFER:
            raise ValueError(f"GRBL line longer than {RX_BUFFER} bytes: {line!r}")
        deadline = time.monotonic() + (self.timeout if timeout is None else timeout)
        while self._in_flight() + len(data) > RX_BUFFER:
            if time.monotonic() > deadline:
                self._resync()
                if self._in_flight() + len(data) > RX_BUFFER:
                    raise CommunicationError(self.name, "buffer_stalled",
                                             f"{self._in_flight()} bytes never acknowledged")
            time.sleep(0.001)
        pending = _Pending(line.strip(), len(data))
        with self._state_lock:
            self._pending.append(pending)
            self.max_in_flight = max(self.max_in_flight, sum(p.length for p in self._pending))
        self.serial.write(data)
        return pending

    def _resync(self) -> None:
        """After a lost answer: if GRBL's RX buffer is empty, nothing is in flight."""
        try:
            st = self.status(retries=1)
        except CommunicationError:
            return
        if st.rx_free == RX_BUFFER:
            with self._state_lock:
                self._pending.clear()

    def command(self, line: str, timeout: float | None = None, idempotent: bool = False
                ) -> list[str]:
        """Send a line and wait for its ``ok``; returns informational lines it produced.

        ``error:n`` raises :class:`CommandRejected`; an alarm raises :class:`AlarmError`;
        no answer within ``timeout`` raises :class:`CommunicationError` — after bounded
        re-sends when ``idempotent``."""
        timeout = self.timeout if timeout is None else timeout
        with self._lock:
            tries = self.retries + 1 if idempotent else 1
            for attempt in range(tries):
                pending = self.send(line, timeout)
                if pending.done.wait(timeout):
                    return self._check_reply(line, pending)
                self._resync()
                if attempt + 1 < tries and self.alarm is None:
                    continue
            if self.alarm is not None:
                raise AlarmError(self.name, self._alarm_faults(), f"during {line!r}")
            raise CommunicationError(self.name, "timeout",
                                     f"no answer to {line!r} after {tries} tries")

    def _check_reply(self, line: str, pending: _Pending) -> list[str]:
        if pending.reply.startswith("error:"):
            code = int(pending.reply[6:]) if pending.reply[6:].isdigit() else -1
            if code == 9 and self.alarm is not None:
                raise AlarmError(self.name, self._alarm_faults(), f"{line!r} locked out")
            raise CommandRejected(self.name, pending.reply,
                                  f"{ERROR_NAMES.get(code, 'error')} on {line!r}")
        if pending.reply == "reset":
            raise CommunicationError(self.name, "reset", f"controller reset during {line!r}")
        return pending.info

    def _alarm_faults(self) -> tuple[str, ...]:
        code = self.alarm or 0
        return (f"ALARM:{code}", ALARM_NAMES.get(code, "alarm"))

    def status(self, retries: int | None = None) -> GrblStatus:
        """``?`` with bounded retries on a lost or garbled report."""
        tries = (self.retries if retries is None else retries) + 1
        for _ in range(tries):
            with self._state_lock:
                seq = self._status_seq
                self._status_event.clear()
            self.realtime(b"?")
            deadline = time.monotonic() + min(self.timeout, 0.25)
            while time.monotonic() < deadline:
                if self._status_event.wait(0.01):
                    with self._state_lock:
                        if self._status_seq > seq and self._status is not None:
                            return self._status
                        self._status_event.clear()
        raise CommunicationError(self.name, "timeout", f"no status report after {tries} tries")

    # -- operations ---------------------------------------------------------------------
    def info(self) -> DeviceInfo:
        self.command("$I", idempotent=True)
        return DeviceInfo(self.name, self.backend, self.port_name, "GRBL", self.version)

    def wait_banner(self, timeout: float = 2.0) -> str:
        self._banner_event.wait(timeout)
        return self.banner

    def home(self, timeout: float = 60.0) -> None:
        """``$H``: answers ``ok`` only once the cycle is done."""
        self.alarm = None
        self.command("$H", timeout=timeout)

    def unlock(self) -> None:
        """``$X``: leave the alarm state (position may be untrusted after ALARM:1/3)."""
        self.command("$X", idempotent=True)
        self.alarm = None

    def move(self, targets: Mapping[str, float], feed: float | None = None) -> None:
        """Absolute move of several axes (joint units) in one G-code line; ``feed`` in joint
        units per second."""
        if self.alarm is not None:
            raise AlarmError(self.name, self._alarm_faults(), "move refused")
        words = " ".join(f"{k}{v * self.scales[k]:.4f}" for k, v in targets.items())
        if feed:
            wire_feed = min(feed * self.scales[k] for k in targets) * 60.0
            self.command(f"G90 G1 {words} F{wire_feed:.1f}", idempotent=True)
        else:
            self.command(f"G90 G0 {words}", idempotent=True)

    def jog(self, letter: str, delta: float, feed: float) -> None:
        """Relative jog (``$J=G91 ...``) by ``delta`` joint units at ``feed`` per second;
        cancel with :meth:`jog_cancel`."""
        scale = self.scales[letter]
        self.command(f"$J=G91 G21 {letter}{delta * scale:.4f} F{feed * scale * 60:.1f}")

    def jog_cancel(self) -> None:
        self.realtime(b"\x85")

    def feed_hold(self) -> None:
        self.realtime(b"!")

    def resume(self) -> None:
        self.realtime(b"~")

    def soft_reset(self, timeout: float = 2.0) -> None:
        self._banner_event.clear()
        self.realtime(b"\x18")
        if not self._banner_event.wait(timeout):
            raise CommunicationError(self.name, "timeout", "no banner after soft reset")

    def wait_idle(self, goals: Mapping[str, float], tolerances: Mapping[str, float],
                  timeout: float) -> float:
        """Poll status until Idle with every axis within tolerance of its goal (joint
        units)."""
        t0 = time.monotonic()
        letters = list(self.scales)
        while True:
            st = self.status()
            if st.state == "Alarm" or self.alarm is not None:
                if self.alarm is None:
                    self.alarm = 0
                raise AlarmError(self.name, self._alarm_faults(), "while moving")
            if st.state == "Idle":
                ok = all(abs(st.mpos["XYZ".index(k)] / self.scales[k] - goals[k])
                         <= tolerances[k] for k in goals if k in letters)
                if ok:
                    return time.monotonic() - t0
            if time.monotonic() - t0 > timeout:
                raise DeviceTimeout(self.name, "settle_timeout",
                                    f"state {st.state} at {st.mpos} after {timeout}s")
            time.sleep(0.005)


class GrblAxis:
    """One GRBL axis (``X``/``Y``/``Z``) as an :class:`~lightslab.drivers.Axis`: targets,
    ``limits`` and ``tolerance`` in the joint's unit (mm for a gantry axis)."""

    backend = "grbl"

    def __init__(self, controller: GrblController, letter: str, name: str,
                 limits: tuple[float, float], tolerance: float = 0.1,
                 velocity: float | None = None) -> None:
        if letter not in "XYZ" or len(letter) != 1:
            raise ValueError(f"GRBL axis must be X, Y or Z, got {letter!r}")
        self.ctl = controller
        self.letter = letter
        self.name = name
        self.limits = (float(limits[0]), float(limits[1]))
        self.tolerance = tolerance
        self.velocity = velocity
        self.goal: float | None = None

    def check_limits(self, target: float) -> None:
        lo, hi = self.limits
        if not (math.isfinite(target) and lo <= target <= hi):
            raise SoftLimitError(self.name, "soft_limit",
                                 f"target {target:.6g} outside [{lo:.6g}, {hi:.6g}]")

    def info(self) -> DeviceInfo:
        i = self.ctl.info()
        return DeviceInfo(self.name, "grbl", f"{i.port}#{self.letter}", i.model, i.firmware)

    def home(self, timeout: float = 60.0) -> None:
        """``$H`` homes every axis of the controller (GRBL has no per-axis homing)."""
        self.ctl.home(timeout)
        self.goal = None

    def move_to(self, target: float) -> None:
        self.check_limits(target)
        self.ctl.move({self.letter: target}, self.velocity)
        self.goal = target

    def position(self) -> float:
        return self.ctl.status().mpos["XYZ".index(self.letter)] / self.ctl.scales[self.letter]

    def jog(self, delta: float, speed: float) -> None:
        """Jog by ``delta`` (joint units) at ``speed`` (per s) as an absolute ``$J=G90`` target, so
        the soft limits are checked before sending; stop early with ``ctl.jog_cancel()``."""
        target = self.position() + delta
        self.check_limits(target)
        scale = self.ctl.scales[self.letter]
        self.ctl.command(f"$J=G90 G21 {self.letter}{target * scale:.4f} F{speed * scale * 60:.1f}")
        self.goal = target

    def status(self) -> AxisStatus:
        st = self.ctl.status()
        pos = st.mpos["XYZ".index(self.letter)] / self.ctl.scales[self.letter]
        faults: list[str] = []
        if st.state == "Alarm" and self.ctl.alarm is not None:
            faults.extend(self.ctl._alarm_faults())
        if self.letter in st.pins:
            faults.append("limit_switch")
        in_pos = st.state == "Idle" and (self.goal is None or
                                         abs(pos - self.goal) <= self.tolerance)
        return AxisStatus(pos, st.state in ("Run", "Jog", "Home"), in_pos,
                          self.ctl.alarm is None and st.state != "Alarm", tuple(faults))

    def faults(self) -> tuple[str, ...]:
        return self.status().faults

    def wait_settled(self, timeout: float = 10.0) -> float:
        goal = self.goal if self.goal is not None else self.position()
        return self.ctl.wait_idle({self.letter: goal}, {self.letter: self.tolerance}, timeout)

    def stop(self) -> None:
        """Feed hold, then a soft reset to flush the planner (GRBL keeps the position when
        the reset comes after the hold has stopped the motion)."""
        self.ctl.feed_hold()
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:
            st = self.ctl.status()
            if st.state in ("Idle", "Alarm") or (st.state == "Hold" and st.sub == 0):
                break
            time.sleep(0.005)
        self.ctl.soft_reset()
        self.goal = None

    def clear_faults(self) -> None:
        self.ctl.unlock()


def grbl_move(axes: Sequence[GrblAxis], targets: Sequence[float]) -> None:
    """Move several axes of one controller in one line (limits checked first)."""
    for axis, target in zip(axes, targets, strict=True):
        axis.check_limits(target)
    vel = [a.velocity for a in axes if a.velocity]
    axes[0].ctl.move({a.letter: t for a, t in zip(axes, targets, strict=True)},
                     min(vel) if vel else None)
    for axis, target in zip(axes, targets, strict=True):
        axis.goal = target

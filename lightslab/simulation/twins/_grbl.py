"""A GRBL 1.1 motion-controller emulator on a pty, its axes driving :class:`MotionPlant`
joints.

What it speaks (GRBL 1.1 interface docs): the ``Grbl 1.1h ['$' for help]`` banner; lines
answered ``ok`` / ``error:n`` once taken into the planner; a 128-byte serial RX buffer and a
16-block planner (a client that does not count characters overflows it, which the twin
records in ``rx_overflows``); real-time bytes ``?`` (status report
``<State|MPos:x,y,z|Bf:planner,rx|FS:feed,0|Pn:XYZ>``), ``!`` feed hold, ``~`` resume,
``0x18`` soft reset, ``0x85`` jog cancel; ``$H`` homing, ``$X`` unlock, ``$I`` build info,
``$$`` settings, ``$J=`` jogging, ``G0``/``G1``/``G4``/``G90``/``G91``/``G21``.

Units on the wire: millimetres (or degrees for a rotary axis: each axis has ``scale`` =
wire units per plant unit, 1.0 for a gantry axis in mm) and mm/min feeds. Soft limits
(``$20=1``) make a move outside the travel raise ``ALARM:2`` and a jog beyond it
``error:15``; a limit switch trip raises ``ALARM:1``. Homing is enabled (``$22=1``), so
the controller starts in Alarm until ``$H`` or ``$X``.

Faults (``self.faults.inject``): ``drop`` (the next response line is lost), ``late``
(sent after ``value`` s), ``garble`` (the next response line is noise), ``alarm``
(``ALARM:value`` now), ``limit`` (``target`` = axis letter trips its switch: ``ALARM:1``).
"""

from __future__ import annotations

import contextlib
import os
import re
import select
import threading
import time
from collections import deque
from dataclasses import dataclass

from ._faults import FaultInjector, Pty
from ._plant import MotionPlant

BANNER = "Grbl 1.1h ['$' for help]"
VERSION = "1.1h.20190825"
RX_BUFFER = 128
PLANNER_BLOCKS = 16
_WORD = re.compile(r"([A-Z])([-+]?(?:\d+\.?\d*|\.\d+))")


@dataclass
class GrblAxisMap:
    """Axis ``letter`` drives plant ``joint``; ``scale`` wire units (mm or deg) per plant
    unit (mm or rad); ``max_rate`` in wire units per minute (``$110``..)."""

    letter: str
    joint: str
    scale: float = 1.0
    max_rate: float = 12000.0


@dataclass
class _Block:
    targets: dict[str, float]  # letter -> wire units, absolute
    feed: float  # wire units / min
    jog: bool = False
    dwell_s: float = 0.0


class GrblTwin:
    """Serve one GRBL controller on a pty until :meth:`close`."""

    def __init__(
        self,
        plant: MotionPlant,
        axes: list[GrblAxisMap] | None = None,
        faults: FaultInjector | None = None,
        homing_required: bool = True,
    ) -> None:
        self.plant = plant
        axes = axes if axes is not None else [GrblAxisMap("X", "x"), GrblAxisMap("Y", "y")]
        self.axes = {a.letter: a for a in axes}
        self.faults = faults if faults is not None else FaultInjector()
        self.homing_required = homing_required
        self.rx_overflows = 0
        self.max_rx_fill = 0
        self.lines_received = 0
        self._pty = Pty()
        self.path = self._pty.path
        self._stop = threading.Event()
        self._lock = threading.RLock()
        self._rx = bytearray()
        self._planner: deque[_Block] = deque()
        self._current: _Block | None = None
        self._dwell_until = 0.0
        self._state = "Alarm" if homing_required else "Idle"
        self._alarm = 0
        self._hold = False
        self._absolute = True
        self._feed = 0.0
        self._thread = threading.Thread(target=self._serve, name="grbl-twin", daemon=True)
        self._thread.start()
        self._send_line("")
        self._send_line(BANNER)
        if homing_required:
            self._send_line("[MSG:'$H'|'$X' to unlock]")

    def __enter__(self) -> GrblTwin:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._pty.close()

    # -- output -------------------------------------------------------------------------
    def _write(self, text: str) -> None:
        with contextlib.suppress(OSError):
            os.write(self._pty.master_fd, text.encode("ascii"))

    def _send_line(self, line: str, faultable: bool = False) -> None:
        if faultable:
            if self.faults.take("drop") is not None:
                return
            if (late := self.faults.take("late")) is not None:
                time.sleep(late.value if late.value is not None else 0.2)
            if self.faults.take("garble") is not None:
                line = "".join(chr(0x21 + (ord(c) * 7) % 90) for c in line) or "#"
        self._write(line + "\r\n")

    # -- serving ------------------------------------------------------------------------
    def _serve(self) -> None:
        fd = self._pty.master_fd
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([fd], [], [], 0.002)
                data = os.read(fd, 4096) if ready else b""
            except OSError:
                return
            with self._lock:
                for byte in data:
                    self._receive(byte)
                self._inject()
                self._run_planner()
                self._take_lines()

    def _receive(self, byte: int) -> None:
        if byte == ord("?"):
            self._send_line(self._status_report(), faultable=True)
        elif byte == ord("!"):
            self._feed_hold()
        elif byte == ord("~"):
            self._resume()
        elif byte == 0x18:
            self._soft_reset()
        elif byte == 0x85:
            self._jog_cancel()
        elif byte >= 0x80:
            pass  # other extended real-time commands (overrides) are accepted and ignored
        else:
            if len(self._rx) >= RX_BUFFER:
                self.rx_overflows += 1  # a real GRBL would lose this byte
                return
            self._rx.append(byte)
            self.max_rx_fill = max(self.max_rx_fill, len(self._rx))

    def _take_lines(self) -> None:
        """Take complete lines from the RX buffer while the planner has room."""
        while len(self._planner) < PLANNER_BLOCKS - 1:
            nl = self._rx.find(b"\n")
            if nl < 0:
                return
            raw = bytes(self._rx[:nl])
            del self._rx[:nl + 1]
            self.lines_received += 1
            line = raw.decode("ascii", "replace").strip().upper().replace(" ", "")
            if not line:
                continue
            reply = self._execute(line)
            if reply is not None:
                self._send_line(reply, faultable=True)

    def _inject(self) -> None:
        if (fault := self.faults.take("alarm")) is not None:
            self._raise_alarm(int(fault.value or 1))
        for letter, axis in self.axes.items():
            if self.faults.take("limit", letter) is not None:
                self.plant.trip_limit(axis.joint)
                self._raise_alarm(1)

    # -- motion -------------------------------------------------------------------------
    def _mpos(self) -> dict[str, float]:
        return {k: self.plant.position(a.joint) * a.scale for k, a in self.axes.items()}

    def _moving(self) -> bool:
        return any(self.plant.is_moving(a.joint) for a in self.axes.values())

    def _start_block(self, block: _Block) -> None:
        self._current = block
        if block.dwell_s > 0:
            self._dwell_until = self.plant.clock.now() + block.dwell_s
            return
        for letter, target in block.targets.items():
            axis = self.axes[letter]
            v_wire = min(block.feed, axis.max_rate) if block.feed > 0 else axis.max_rate
            self.plant.move(axis.joint, target / axis.scale, v_wire / 60.0 / axis.scale)

    def _run_planner(self) -> None:
        if self._state in ("Alarm", "Home") or self._hold:
            if self._hold and self._state.startswith("Hold") and not self._moving():
                self._state = "Hold:0"
            return
        for axis in self.axes.values():
            if self.plant.limit_tripped(axis.joint):
                self._raise_alarm(1)
                return
        if self._current is not None:
            busy = (self._moving() if self._current.dwell_s == 0
                    else self.plant.clock.now() < self._dwell_until)
            if busy:
                return
            self._current = None
        if self._planner:
            block = self._planner.popleft()
            self._state = "Jog" if block.jog else "Run"
            self._start_block(block)
        elif self._state in ("Run", "Jog"):
            self._state = "Idle"

    def _halt(self) -> None:
        for axis in self.axes.values():
            self.plant.trip_limit(axis.joint)  # dead stop ...
            self.plant.clear_limit(axis.joint)  # ... without a switch

    def _raise_alarm(self, code: int) -> None:
        was_moving = self._moving()
        if was_moving:
            self._halt()
        self._planner.clear()
        self._current = None
        self._state = "Alarm"
        self._alarm = code
        self._hold = False
        for axis in self.axes.values():
            self.plant.set_homed(axis.joint, False)
        self._send_line(f"ALARM:{code}")

    def _feed_hold(self) -> None:
        if self._state == "Jog":
            self._jog_cancel()
        elif self._state == "Run":
            self._hold = True
            self._state = "Hold:1"
            for axis in self.axes.values():
                self.plant.stop(axis.joint)

    def _resume(self) -> None:
        if self._hold:
            self._hold = False
            self._state = "Run"
            if self._current is not None:
                self._start_block(self._current)

    def _jog_cancel(self) -> None:
        if self._state == "Jog" or (self._current is not None and self._current.jog):
            for axis in self.axes.values():
                self.plant.stop(axis.joint)
            self._planner = deque(b for b in self._planner if not b.jog)
            self._current = None
            self._state = "Idle"

    def _soft_reset(self) -> None:
        lost = self._state in ("Run", "Jog", "Home") and self._moving()
        self._rx.clear()
        self._planner.clear()
        self._current = None
        self._hold = False
        if lost:  # steps were cut mid-move: the position can no longer be trusted
            self._halt()
            self._send_line("ALARM:3")
            for axis in self.axes.values():
                self.plant.set_homed(axis.joint, False)
            self._state, self._alarm = "Alarm", 3
        elif self._state != "Alarm":
            self._state = "Idle"
        self._send_line("")
        self._send_line(BANNER)
        if self._state == "Alarm":
            self._send_line("[MSG:'$H'|'$X' to unlock]")

    def _status_report(self) -> str:
        mpos = self._mpos()
        coords = ",".join(f"{mpos.get(k, 0.0):.3f}" for k in ("X", "Y", "Z"))
        feed = 0.0
        if self._moving():
            feed = max(abs(self.plant.velocity(a.joint)) * a.scale * 60.0
                       for a in self.axes.values())
        rx_free = RX_BUFFER - len(self._rx)
        blocks_free = PLANNER_BLOCKS - 1 - len(self._planner)
        report = f"<{self._state}|MPos:{coords}|Bf:{blocks_free},{rx_free}|FS:{feed:.0f},0"
        pins = "".join(k for k, a in self.axes.items() if self.plant.limit_tripped(a.joint))
        if pins:
            report += f"|Pn:{pins}"
        return report + ">"

    # -- line execution -----------------------------------------------------------------
    def _execute(self, line: str) -> str | None:
        if line.startswith("$"):
            return self._dollar(line)
        if self._state == "Alarm":
            return "error:9"  # G-code locked out during alarm
        words = _WORD.findall(line)
        if not words or "".join(f"{k}{v}" for k, v in words) != line:
            return "error:1" if not line[0].isalpha() else "error:20"
        return self._gcode(words, jog=False)

    def _gcode(self, words: list[tuple[str, str]], jog: bool) -> str:
        motion = 0 if not jog else 1
        absolute = self._absolute
        dwell = 0.0
        targets: dict[str, float] = {}
        feed = self._feed
        mpos = self._mpos()
        for letter, value in words:
            num = float(value)
            if letter == "G":
                if num in (0, 1):
                    motion = int(num)
                elif num == 4:
                    motion = 4
                elif num in (90, 91):
                    absolute = num == 90
                elif num in (21, 53, 17, 94):
                    pass
                else:
                    return "error:20"
            elif letter == "F":
                feed = num
            elif letter == "P":
                dwell = num
            elif letter in self.axes:
                targets[letter] = num
            elif letter in "XYZABC":
                return "error:20"  # no such axis on this controller
            else:
                return "error:20"
        if not jog:
            self._absolute = absolute
            self._feed = feed
        if motion == 4:
            self._planner.append(_Block({}, 0.0, dwell_s=dwell))
            return "ok"
        if not targets:
            return "ok"
        if motion == 1 and feed <= 0:
            return "error:22"  # undefined feed rate
        absolute_targets = {k: (v if absolute else mpos[k] + v) for k, v in targets.items()}
        for letter, target in absolute_targets.items():
            axis = self.axes[letter]
            lo, hi = self.plant.spec(axis.joint).travel
            if not lo * axis.scale - 1e-6 <= target <= hi * axis.scale + 1e-6:
                if jog:
                    return "error:15"  # jog travel exceeded
                self._raise_alarm(2)  # soft limit
                return "ok"
        self._planner.append(_Block(absolute_targets, feed if motion == 1 else 0.0, jog=jog))
        return "ok"

    def _dollar(self, line: str) -> str:
        if line == "$H":
            return self._home()
        if line == "$X":
            if self._state == "Alarm":
                self._state, self._alarm = "Idle", 0
                for axis in self.axes.values():
                    self.plant.clear_limit(axis.joint)
                self._send_line("[MSG:Caution: Unlocked]")
            return "ok"
        if line == "$I":
            self._send_line(f"[VER:{VERSION}:]")
            self._send_line(f"[OPT:V,{PLANNER_BLOCKS - 1},{RX_BUFFER}]")
            return "ok"
        if line == "$$":
            for n, value in ((10, 3), (20, 1), (21, 1), (22, 1 if self.homing_required else 0)):
                self._send_line(f"${n}={value}")
            for i, axis in enumerate(self.axes.values()):
                self._send_line(f"${110 + i}={axis.max_rate:.3f}")
            return "ok"
        if line == "$G":
            self._send_line(f"[GC:G{0} G54 G17 G21 G{90 if self._absolute else 91} G94 M5 M9 "
                            f"T0 F{self._feed:.0f} S0]")
            return "ok"
        if line.startswith("$J="):
            if self._state not in ("Idle", "Jog"):
                return "error:8" if self._state != "Alarm" else "error:9"
            words = _WORD.findall(line[3:])
            if not words or "".join(f"{k}{v}" for k, v in words) != line[3:]:
                return "error:2"
            if not any(k == "F" for k, _ in words):
                return "error:22"
            return self._gcode(words, jog=True)
        return "error:3"

    def _home(self) -> str:
        """Homing cycle: blocks the line (``ok`` after it finishes), as GRBL does."""
        if self._state not in ("Idle", "Alarm"):
            return "error:8"
        self._state = "Home"
        for axis in self.axes.values():
            self.plant.clear_limit(axis.joint)
            self.plant.home(axis.joint)
        # Serve real-time status requests while the cycle runs.
        fd = self._pty.master_fd
        deadline = time.monotonic() + 120.0
        while self._moving() and not self._stop.is_set() and time.monotonic() < deadline:
            ready, _, _ = select.select([fd], [], [], 0.002)
            if ready:
                for byte in os.read(fd, 4096):
                    if byte == ord("?"):
                        self._send_line(self._status_report(), faultable=True)
                    elif byte == 0x18:
                        self._halt()
                        self._state = "Alarm"
                        self._send_line("ALARM:6")  # homing fail: reset during the cycle
                        return "ok"
                    elif byte < 0x80 and byte not in b"!~":
                        self._rx.append(byte)
        self._state, self._alarm = "Idle", 0
        return "ok"

"""Fault injection shared by every twin, and the pty helper the serial twins use."""

from __future__ import annotations

import contextlib
import os
import threading
import tty
from collections import defaultdict
from dataclasses import dataclass

#: Fault kinds a twin may understand (each twin documents which it takes).
FAULT_KINDS: tuple[str, ...] = (
    "drop",  # the next reply is never sent
    "late",  # the next reply is sent after ``value`` wall seconds (default 0.2)
    "garble",  # the next reply is corrupted (bad CRC / bad checksum / noise)
    "exception",  # Modbus: the next request answers exception code ``value``
    "overload",  # servo/drive overload (persists until reboot / alarm reset)
    "overheat",  # servo overheating (persists until reboot)
    "limit",  # the axis ``target`` trips its limit switch now
    "alarm",  # GRBL: ALARM:``value`` now
    "frame_drop",  # camera: ``count`` frames are never delivered
    "stale_frame",  # camera: the next read returns a frame from before the request
)


@dataclass
class Fault:
    kind: str
    value: float | None = None
    target: str | int | None = None


class FaultInjector:
    """A thread-safe queue of one-shot faults: ``inject`` arms them, the twin ``take``s
    one per request (so ``count=3`` faults three consecutive requests)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._armed: dict[str, list[Fault]] = defaultdict(list)
        self.fired: dict[str, int] = defaultdict(int)

    def inject(
        self, kind: str, count: int = 1, value: float | None = None,
        target: str | int | None = None,
    ) -> None:
        if kind not in FAULT_KINDS:
            raise ValueError(f"unknown fault kind {kind!r} (have {', '.join(FAULT_KINDS)})")
        with self._lock:
            self._armed[kind].extend(Fault(kind, value, target) for _ in range(count))

    def take(self, kind: str, target: str | int | None = None) -> Fault | None:
        """Pop one armed fault of ``kind`` (for ``target``, or untargeted)."""
        with self._lock:
            queue = self._armed.get(kind)
            if not queue:
                return None
            for i, fault in enumerate(queue):
                if fault.target is None or target is None or fault.target == target:
                    del queue[i]
                    self.fired[kind] += 1
                    return fault
            return None

    def clear(self) -> None:
        with self._lock:
            self._armed.clear()

    def pending(self, kind: str) -> int:
        with self._lock:
            return len(self._armed.get(kind, ()))


class Pty:
    """A pseudo-terminal pair in raw mode: the twin owns ``master_fd``; a client opens
    ``path`` (the slave) as a serial port. The twin keeps the slave open too, so the
    master never sees EIO when a client closes and reopens the port."""

    def __init__(self) -> None:
        self.master_fd, self.slave_fd = os.openpty()
        tty.setraw(self.slave_fd)
        self.path = os.ttyname(self.slave_fd)

    def close(self) -> None:
        for fd in (self.master_fd, self.slave_fd):
            with contextlib.suppress(OSError):
                os.close(fd)

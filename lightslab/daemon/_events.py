"""An in-process event log: monotonically numbered events kept in a bounded ring, so a
reconnecting SSE client that sends ``Last-Event-ID`` gets what it missed (as long as it is
still in the ring), and readers can block until something new arrives."""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any, Literal

from ._models import Event

EventKind = Literal["transition", "progress", "log"]


class EventLog:
    """Thread-safe event log. ``first_id`` continues a journal's numbering after a
    restart; ``sink`` (e.g. the journal) is called with every event appended."""

    def __init__(self, capacity: int = 10_000, first_id: int = 1,
                 sink: Callable[[Event], None] | None = None, clock_ids: bool = False) -> None:
        self._events: deque[Event] = deque(maxlen=capacity)
        self._next_id = first_id
        #: ids at least the UNIX time in ms: ids of events a restarted daemon did not keep
        #: (it journals transitions only) are never handed out again
        self._clock_ids = clock_ids
        self._cond = threading.Condition()
        self._sink = sink

    @property
    def last_id(self) -> int:
        with self._cond:
            return self._next_id - 1

    def append(self, kind: EventKind, data: dict[str, Any]) -> Event:
        with self._cond:
            now = time.time()
            if self._clock_ids:
                self._next_id = max(self._next_id, int(now * 1e3))
            ev = Event(id=self._next_id, kind=kind, time=now, data=data)
            self._next_id += 1
            self._events.append(ev)
            self._cond.notify_all()
        if self._sink is not None:
            self._sink(ev)
        return ev

    def since(self, last_id: int, timeout_s: float = 0.0) -> list[Event]:
        """Events with ``id > last_id``, waiting up to ``timeout_s`` for one to come."""
        deadline = time.monotonic() + max(0.0, timeout_s)
        with self._cond:
            while True:
                if self._next_id - 1 > last_id:
                    return [e for e in self._events if e.id > last_id]
                left = deadline - time.monotonic()
                if left <= 0:
                    return []
                self._cond.wait(left)

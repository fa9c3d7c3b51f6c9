"""The scan journal: SQLite in WAL mode under ``STATE_DIR/journal.sqlite``.

At scan start it stores the recipe (JSON and hash) and the frozen, ordered plan, one row
per step; resume reads the plan back and never re-derives the order. A step is marked
committed only after its raw capture and its reprojected image are on disk, so after a
crash the first uncommitted step is where the scan goes on. Events (transitions with their
cause, progress) are appended too, so SSE ids continue across restarts.

Times are UNIX seconds (UTC). ``synchronous=FULL``: a commit survives a power cut.
"""

from __future__ import annotations

import json
import sqlite3
import threading
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from ._models import DaemonState, Event, ScanRecord
from ._plan import Step

SCHEMA = """
CREATE TABLE IF NOT EXISTS scans (
    id TEXT PRIMARY KEY, name TEXT NOT NULL, state TEXT NOT NULL,
    recipe_json TEXT NOT NULL, recipe_path TEXT, recipe_hash TEXT NOT NULL,
    output TEXT NOT NULL, images_total INTEGER NOT NULL, images_done INTEGER NOT NULL DEFAULT 0,
    created_at REAL NOT NULL, started_at REAL, finished_at REAL, last_error TEXT,
    meta_json TEXT NOT NULL DEFAULT '{}'
);
CREATE TABLE IF NOT EXISTS steps (
    scan_id TEXT NOT NULL, idx INTEGER NOT NULL, k INTEGER NOT NULL, iv INTEGER NOT NULL,
    iu INTEGER NOT NULL, step_json TEXT NOT NULL, committed INTEGER NOT NULL DEFAULT 0,
    committed_at REAL, timings_json TEXT,
    PRIMARY KEY (scan_id, idx)
);
CREATE TABLE IF NOT EXISTS events (
    id INTEGER PRIMARY KEY, time REAL NOT NULL, kind TEXT NOT NULL, data_json TEXT NOT NULL
);
"""


class Journal:
    """Thread-safe access to the journal (one connection, one lock)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._db = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None)
        self._lock = threading.Lock()
        with self._lock:
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=FULL")
            self._db.executescript(SCHEMA)

    @contextmanager
    def _tx(self) -> Iterator[sqlite3.Cursor]:
        with self._lock:
            cur = self._db.cursor()
            cur.execute("BEGIN IMMEDIATE")
            try:
                yield cur
            except BaseException:
                cur.execute("ROLLBACK")
                raise
            cur.execute("COMMIT")

    def close(self) -> None:
        with self._lock:
            self._db.close()

    # -- scans -----------------------------------------------------------------------------
    def create_scan(self, scan_id: str, name: str, recipe: dict[str, Any], recipe_path: str | None,
                    recipe_hash: str, output: str, steps: Sequence[Step],
                    meta: dict[str, Any]) -> None:
        now = time.time()
        with self._tx() as cur:
            cur.execute(
                "INSERT INTO scans (id, name, state, recipe_json, recipe_path, recipe_hash, output,"
                " images_total, created_at, meta_json) VALUES (?,?,?,?,?,?,?,?,?,?)",
                (scan_id, name, DaemonState.READY.value, json.dumps(recipe), recipe_path,
                 recipe_hash, output, len(steps), now, json.dumps(meta)))
            cur.executemany(
                "INSERT INTO steps (scan_id, idx, k, iv, iu, step_json) VALUES (?,?,?,?,?,?)",
                [(scan_id, s.index, s.k, s.iv, s.iu, json.dumps(s.to_dict())) for s in steps])

    def add_steps(self, scan_id: str, steps: Sequence[Step]) -> int:
        """Append steps planned during a scan (a calibration's gantry set, planned with the
        lens just fitted); they are frozen from then on. Returns the new total."""
        with self._tx() as cur:
            cur.executemany(
                "INSERT OR IGNORE INTO steps (scan_id, idx, k, iv, iu, step_json) "
                "VALUES (?,?,?,?,?,?)",
                [(scan_id, s.index, s.k, s.iv, s.iu, json.dumps(s.to_dict())) for s in steps])
            total = cur.execute("SELECT COUNT(*) FROM steps WHERE scan_id = ?",
                                (scan_id,)).fetchone()[0]
            cur.execute("UPDATE scans SET images_total = ? WHERE id = ?", (total, scan_id))
        return int(total)

    def set_state(self, scan_id: str, state: DaemonState, error: str | None = None,
                  finished: bool = False, started: bool = False) -> None:
        now = time.time()
        with self._tx() as cur:
            cur.execute("UPDATE scans SET state = ? WHERE id = ?", (state.value, scan_id))
            if error is not None:
                cur.execute("UPDATE scans SET last_error = ? WHERE id = ?", (error, scan_id))
            if finished:
                cur.execute("UPDATE scans SET finished_at = ? WHERE id = ?", (now, scan_id))
            if started:
                cur.execute("UPDATE scans SET started_at = COALESCE(started_at, ?), "
                            "finished_at = NULL WHERE id = ?", (now, scan_id))

    def steps(self, scan_id: str) -> list[tuple[Step, bool]]:
        with self._lock:
            rows = self._db.execute(
                "SELECT step_json, committed FROM steps WHERE scan_id = ? ORDER BY idx",
                (scan_id,)).fetchall()
        return [(Step.from_dict(json.loads(j)), bool(c)) for j, c in rows]

    def commit_step(self, scan_id: str, idx: int, timings: dict[str, float]) -> int:
        """Mark one step committed; returns the scan's images done. Idempotent."""
        with self._tx() as cur:
            cur.execute("UPDATE steps SET committed = 1, committed_at = ?, timings_json = ? "
                        "WHERE scan_id = ? AND idx = ? AND committed = 0",
                        (time.time(), json.dumps(timings), scan_id, idx))
            done = cur.execute("SELECT COUNT(*) FROM steps WHERE scan_id = ? AND committed = 1",
                               (scan_id,)).fetchone()[0]
            cur.execute("UPDATE scans SET images_done = ? WHERE id = ?", (done, scan_id))
        return int(done)

    def step_timings(self, scan_id: str) -> list[dict[str, float]]:
        with self._lock:
            rows = self._db.execute(
                "SELECT timings_json FROM steps WHERE scan_id = ? AND committed = 1 "
                "ORDER BY committed_at", (scan_id,)).fetchall()
        return [json.loads(r[0]) for r in rows if r[0]]

    def meta(self, scan_id: str) -> dict[str, Any]:
        with self._lock:
            row = self._db.execute("SELECT meta_json FROM scans WHERE id = ?", (scan_id,)).fetchone()
        return json.loads(row[0]) if row else {}

    def _record(self, row: tuple[Any, ...]) -> ScanRecord:
        (sid, state, recipe_json, recipe_path, recipe_hash, output, total, done, started,
         finished, error) = row
        return ScanRecord(id=sid, state=DaemonState(state), recipe=json.loads(recipe_json),
                          recipe_path=recipe_path, recipe_hash=recipe_hash, output=output,
                          images_done=done, images_total=total, started_at=started,
                          finished_at=finished, last_error=error)

    _COLS = ("id, state, recipe_json, recipe_path, recipe_hash, output, images_total, "
             "images_done, started_at, finished_at, last_error")

    def scan(self, scan_id: str) -> ScanRecord | None:
        with self._lock:
            row = self._db.execute(f"SELECT {self._COLS} FROM scans WHERE id = ?",
                                   (scan_id,)).fetchone()
        return self._record(row) if row else None

    def scans(self) -> list[ScanRecord]:
        with self._lock:
            rows = self._db.execute(
                f"SELECT {self._COLS} FROM scans ORDER BY created_at, id").fetchall()
        return [self._record(r) for r in rows]

    def unfinished(self) -> list[ScanRecord]:
        """Scans that were neither done nor aborted, oldest first."""
        return [s for s in self.scans()
                if s.state not in (DaemonState.DONE, DaemonState.ABORTED)]

    # -- events ----------------------------------------------------------------------------
    def append_event(self, ev: Event) -> None:
        with self._tx() as cur:
            cur.execute("INSERT OR REPLACE INTO events (id, time, kind, data_json) VALUES (?,?,?,?)",
                        (ev.id, ev.time, ev.kind, json.dumps(ev.data)))

    def last_event_id(self) -> int:
        with self._lock:
            row = self._db.execute("SELECT MAX(id) FROM events").fetchone()
        return int(row[0] or 0)

    def recent_events(self, n: int) -> list[Event]:
        with self._lock:
            rows = self._db.execute("SELECT id, time, kind, data_json FROM events "
                                    "ORDER BY id DESC LIMIT ?", (n,)).fetchall()
        return [Event(id=i, time=t, kind=k, data=json.loads(d)) for i, t, k, d in reversed(rows)]

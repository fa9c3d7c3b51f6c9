"""What the daemon says about itself: the state enum, immutable status snapshots, scan
records, events and the typed errors the REST layer maps to HTTP codes.

Times are UNIX seconds (``*_at``, UTC) or durations in seconds (``*_s``). Grid indices
are 0-based ``(iv, iu)`` (uv row, column) as in the light field store; ``orientation`` is
1-based ("orientation k of n") because it is shown to operators.
"""

from __future__ import annotations

from enum import StrEnum
from typing import Any, Literal, Protocol

from pydantic import BaseModel, ConfigDict, Field

from lightslab.lightfield import LightslabError


class DaemonState(StrEnum):
    """The daemon's states (see ``docs/daemon.md`` for the diagram)."""

    IDLE = "idle"
    HOMING = "homing"
    READY = "ready"
    SCANNING = "scanning"
    PAUSING = "pausing"
    PAUSED = "paused"
    SUSPENDED = "suspended"
    COMPLETING = "completing"
    DONE = "done"
    ABORTING = "aborting"
    ABORTED = "aborted"
    FAULTED = "faulted"
    ESTOPPED = "estopped"
    INTERRUPTED = "interrupted"


#: States in which a scan is over (its record no longer changes by itself).
TERMINAL_SCAN_STATES = frozenset({DaemonState.DONE, DaemonState.ABORTED})


class DaemonError(LightslabError):
    """Base of the daemon's user-facing errors (one line each)."""


class StateConflict(DaemonError):  # noqa: N818 (HTTP 409 Conflict)
    """A command that the current state does not allow (HTTP 409)."""


class NotFound(DaemonError):  # noqa: N818 (HTTP 404 Not Found)
    """No such scan (HTTP 404)."""


class RecipeError(DaemonError, ValueError):
    """A recipe that cannot be used; the message names ``file:line:column`` and the field
    (HTTP 422)."""


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class DeviceHealth(_Frozen):
    """One device as the daemon last saw it."""

    name: str
    backend: str
    ok: bool
    detail: str = ""


class Status(_Frozen):
    """An immutable snapshot of the daemon (``GET /status``)."""

    state: DaemonState
    scan_id: str | None = None
    images_done: int = 0
    images_total: int = 0
    eta_s: float | None = None
    eta_source: Literal["plan", "measured"] | None = Field(
        default=None, description="plan: estimate_duration(); measured: learned step times")
    last_error: str | None = None
    devices: list[DeviceHealth] = Field(default_factory=list)
    orientation: int | None = Field(default=None, description="1-based orientation k of n")
    orientations: int = 0
    grid_index: tuple[int, int] | None = Field(default=None, description="(iv, iu), 0-based")
    step: int = Field(default=0, description="index of the next step of the frozen plan")
    steps: int = 0
    message: str = ""
    updated_at: float = 0.0


class ScanRecord(_Frozen):
    """One scan of the history (``GET /scans/{id}``). ``output`` is the store path."""

    id: str
    state: DaemonState
    recipe: dict[str, Any]
    recipe_path: str | None = None
    recipe_hash: str
    output: str
    images_done: int = 0
    images_total: int = 0
    started_at: float | None = None
    finished_at: float | None = None
    last_error: str | None = None


class ScanRequest(_Frozen):
    """``POST /scans``: exactly one of ``recipe`` (a recipe as a JSON object),
    ``recipe_yaml`` (its YAML text) or ``recipe_path`` (a file the daemon can read);
    ``out`` overrides the recipe's output store."""

    recipe: dict[str, Any] | None = None
    recipe_yaml: str | None = None
    recipe_path: str | None = None
    out: str | None = None


class Event(_Frozen):
    """One Server-Sent Event: ``kind`` is ``transition`` (data: source, target, cause),
    ``progress`` (data: a :class:`Status` dump) or ``log`` (data: message, level)."""

    id: int
    kind: Literal["transition", "progress", "log"]
    time: float
    data: dict[str, Any]


class Service(Protocol):
    """What the REST layer needs from the daemon (the real one is
    :class:`lightslab.daemon.DaemonService`; tests use fakes)."""

    def status(self) -> Status: ...

    def list_scans(self) -> list[ScanRecord]: ...

    def get_scan(self, scan_id: str) -> ScanRecord: ...

    def start_scan(self, request: ScanRequest) -> ScanRecord: ...

    def pause(self) -> Status: ...

    def resume(self, scan_id: str | None = None) -> Status: ...

    def abort(self) -> Status: ...

    def estop(self) -> Status: ...

    def reset(self) -> Status: ...

    def events_since(self, last_id: int, timeout_s: float = 0.0) -> list[Event]:
        """Events with id > ``last_id``; waits up to ``timeout_s`` for the first one."""
        ...

    def last_event_id(self) -> int:
        """The newest event's id (0 before any)."""
        ...

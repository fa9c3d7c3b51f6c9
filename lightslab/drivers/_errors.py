"""Typed device errors. Every error names the device (the rig file's name for it, e.g.
``pan``) and the fault (a short machine-readable code, e.g. ``overload``, ``timeout``,
``ALARM:1``), so an operator and a retry policy can both act on it."""

from __future__ import annotations

from lightslab.lightfield import LightslabError, RigFileError

__all__ = [
    "AlarmError",
    "CommandRejected",
    "CommunicationError",
    "DeviceError",
    "DeviceTimeout",
    "FrameError",
    "HardwareFault",
    "RigFileError",
    "SoftLimitError",
]


class DeviceError(LightslabError, OSError):
    """A device could not do what was asked. ``device`` and ``fault`` say which and why."""

    def __init__(self, device: str, fault: str, detail: str = "") -> None:
        self.device = device
        self.fault = fault
        self.detail = detail
        msg = f"{device}: {fault}" + (f" ({detail})" if detail else "")
        super().__init__(msg)

    def __str__(self) -> str:
        return f"{self.device}: {self.fault}" + (f" ({self.detail})" if self.detail else "")


class CommunicationError(DeviceError):
    """No valid reply after the bounded retries (timeouts, CRC errors, garbage)."""


class DeviceTimeout(DeviceError):  # noqa: N818 (names the condition)
    """The device answered but did not finish (settle, home, frame) within the timeout."""


class SoftLimitError(DeviceError, ValueError):
    """A target outside the axis's soft limits; raised before anything is sent."""


class HardwareFault(DeviceError):  # noqa: N818 (names the condition)
    """The device reports a fault of its own (servo overload, overheating, drive alarm,
    limit switch trip). ``faults`` lists every active fault code."""

    def __init__(self, device: str, faults: tuple[str, ...], detail: str = "") -> None:
        self.faults = faults
        super().__init__(device, ",".join(faults) or "fault", detail)


class AlarmError(HardwareFault):
    """A motion controller alarm (GRBL ``ALARM:n``, a drive's alarm bit): motion is
    locked until the alarm is cleared (``$X`` / alarm reset / homing)."""


class CommandRejected(DeviceError):  # noqa: N818 (names the condition)
    """The device refused a command (GRBL ``error:n``, a Modbus exception code)."""


class FrameError(DeviceError):
    """A camera could not deliver a fresh frame (dropped, stale or none)."""

"""The ``devices:`` section of a rig file (``configs/rigs/*.yaml``), as the drivers read it.

The whole file has one schema (:class:`lightslab.lightfield.RigFile`, whose docstring
states the units and frames): loading it here checks every section, so a file this module
accepts is one the simulator accepts too, and a typo anywhere (``gantyr:``) is refused at
its line. Every ``devices:`` key names its unit (``limits_mm`` for ``x``/``y``,
``limits_rad`` or ``limits_deg`` for ``pan``, ``tilt``, ``turntable``); a
:class:`JointConfig`'s properties (``limits``, ``scale``, ...) give them in the joint's
unit, mm or rad (:func:`joint_unit`).

Errors are :class:`~lightslab.drivers.RigFileError` whose message starts
``file:line:column:``.
"""

from __future__ import annotations

from pathlib import Path

from lightslab.lightfield import (
    JOINTS,
    CameraConfig,
    DevicesConfig,
    JointConfig,
    RigFile,
    RigFileError,
    SignalConfig,
    joint_unit,
    load_rig_file,
)

__all__ = [
    "JOINTS",
    "CameraConfig",
    "DevicesConfig",
    "JointConfig",
    "RigDevices",
    "SignalConfig",
    "joint_unit",
    "load_rig_devices",
]


class RigDevices:
    """A validated ``devices:`` section plus where it came from and the whole file."""

    def __init__(self, config: DevicesConfig, path: Path, rig: RigFile | None = None) -> None:
        self.config = config
        self.path = path
        self.rig = rig if rig is not None else RigFile(devices=config)

    @property
    def joints(self) -> dict[str, JointConfig]:
        return self.config.joints

    def ports(self) -> set[str]:
        return self.config.ports()


def load_rig_devices(path: str | Path) -> RigDevices:
    """Load the rig file at ``path`` (every section checked) and return its ``devices:``."""
    path = Path(path)
    rig = load_rig_file(path)
    if rig.devices is None:
        raise RigFileError(f"{path}:1:1: devices: no top-level 'devices:' section (the "
                           "drivers need one)")
    return RigDevices(rig.devices, path, rig)

"""Adapter from the simulation's :class:`~lightslab.simulation.SimRig` to the twins'
:class:`Plant`, so the wire-protocol twins move the MuJoCo world and the camera twin
renders it."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from ._plant import JointSpec

#: Profile acceleration as a multiple of the rig's slew speed (per second).
ACCEL_PER_SPEED = 4.0


class SimRigPlant:
    """A :class:`Plant` over a ``SimRig``: set-points are placed kinematically
    (``set_joint_positions``) unless the scene lists ``servo_dynamics``, in which case they
    become motor targets and ``step`` integrates the servos, so positions lag."""

    def __init__(self, rig: Any) -> None:
        self.rig = rig
        self._limits: dict[str, tuple[float, float]] = dict(rig.joint_limits())

    def _clamped(self, targets: Mapping[str, float]) -> dict[str, float]:
        return {k: min(max(float(v), self._limits[k][0]), self._limits[k][1])
                for k, v in targets.items() if k in self._limits}

    def set_joint_targets(self, targets: Mapping[str, float]) -> None:
        if self.rig.effects.dynamic:
            self.rig.set_joint_targets(self._clamped(targets))
        else:
            self.rig.set_joint_positions(self._clamped(targets))

    def joint_positions(self) -> dict[str, float]:
        return dict(self.rig.joint_positions())

    def step(self, dt_s: float) -> None:
        if self.rig.effects.dynamic and dt_s > 0:
            self.rig.step(min(dt_s, 1.0))  # bounded: a long idle need not be integrated


def joint_specs_from_rig(rig: Any) -> list[JointSpec]:
    """Travel from the MJCF joint ranges, slew speeds from the rig file's ``gantry.speed``."""
    sp = rig.rig.gantry.speed
    speeds = {"x": sp.x_mm_s, "y": sp.y_mm_s,  # SimRig's joints: mm and rad
              "pan": math.radians(sp.pan_deg_s), "tilt": math.radians(sp.tilt_deg_s),
              "turntable": math.radians(sp.turntable_deg_s)}
    limits = rig.joint_limits()
    return [JointSpec(name, (float(lo), float(hi)), speeds[name], ACCEL_PER_SPEED * speeds[name])
            for name, (lo, hi) in limits.items()]

"""The rig file (``configs/rigs/*.yaml``): one schema for all its sections, so every
command that reads it (``rig check``, ``sim render-slab --rig``, the daemon, calibration)
accepts and refuses the same files, each problem at its ``file:line:column``.

Sections
--------
* ``gantry:`` geometry of the planar gantry and pan/tilt head (what the simulator and the
  calibration assume);
* ``camera:`` pinhole intrinsics of the rig camera;
* ``devices:`` (optional: a rig file for the simulator alone may leave it out) which
  backend, port, id, register map, unit scale and limits drive every joint, the camera and
  the lights (what the drivers open).

Unknown keys are errors in every section, at their line.

Units
-----
One rule for every section: a key that holds a quantity says its unit in its name.

* ``gantry:`` lengths ``_mm``, angles ``_deg``, speeds ``_mm_s`` / ``_deg_s``
  (``standoff_mm``, ``pan_range_deg``, ``speed.x_mm_s``), masses ``_kg``;
* ``camera:`` OpenCV's intrinsics, all in pixels (``width``, ``height``, ``fx``, ``fy``,
  ``cx``, ``cy``);
* ``devices:`` each joint's quantities in its own unit, named by the key: the linear
  joints ``x`` and ``y`` in mm (``limits_mm``, ``travel_mm``, ``tolerance_mm``,
  ``velocity_mm_s``, ``acceleration_mm_s2``, ``scale_per_mm``), the rotary joints
  ``pan``, ``tilt`` and ``turntable`` in rad or deg, whichever the key says
  (``limits_rad`` or ``limits_deg``, ``velocity_rad_s`` or ``velocity_deg_s``, ...).
  ``scale_per_<unit>`` is device units per joint unit (GRBL mm per mm, Dynamixel ticks per
  rad, Modbus counts per mm or rad); ``zero_counts`` is the device reading at joint zero
  (ticks, counts); ``timeout_s``, ``exposure_s``, ``gain_db`` as they say.

In Python the same convention holds at every public boundary: lengths in mm, angles in
rad. Where one API handles every joint (``Axis.move_to``, ``Rig.move_pose``,
``SimRig.joint_positions``) a joint's unit is fixed by its kind, :func:`joint_unit`: mm
for ``x``/``y``, rad for ``pan``/``tilt``/``turntable`` (``JointConfig.limits`` and the
other properties give the file's values in that unit, degrees converted). The old
unitless ``devices:`` keys (``limits``, ``scale``, ``zero``, ... in metres) are refused at
their line, naming the key that replaces them.

Frames (``gantry:``): the world frame has z up, the turntable axis as its z axis and the
object centre as its origin; the gantry plane is ``y = -standoff_mm``; joint ``x`` moves the
carriage along world +x, joint ``y`` moves it up (world +z); at pan = tilt = 0 the camera
looks along world +y. Intrinsics follow OpenCV: pixel (0, 0) is the centre of the top-left
pixel.

A ``port`` of the form ``twin:NAME`` names a simulated device that ``lightslab rig check``
(or a test) starts and substitutes; a real rig gives device paths (``/dev/ttyUSB0``),
``tcp://HOST:PORT`` for Modbus TCP, or a camera index.
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from ._yaml import FieldError, YamlError, load_yaml_model

JOINTS: tuple[str, ...] = ("x", "y", "pan", "tilt", "turntable")
LINEAR_JOINTS = ("x", "y")
AXIS_BACKENDS = ("dynamixel", "modbus", "grbl")
REQUIRED_REGISTERS = ("target", "command", "status", "actual")
OPTIONAL_REGISTERS = ("alarm_code", "model", "firmware")
STATUS_BITS = ("in_position", "alarm", "homed", "moving", "limit")
COMMANDS = ("move", "home", "reset", "stop")
DXL_TICKS = (0, 4095)  # X-series position mode range


class RigFileError(YamlError):
    """A rig file that cannot be used; the message starts with ``file:line:column:``."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


# -- gantry and camera (simulator, calibration) --------------------------------------------
class JointSpeeds(_Strict):
    """Slew speeds of the kinematic motion profile (and the servo's velocity ceiling)."""

    x_mm_s: float = Field(default=200.0, gt=0)
    y_mm_s: float = Field(default=200.0, gt=0)
    pan_deg_s: float = Field(default=90.0, gt=0)
    tilt_deg_s: float = Field(default=90.0, gt=0)
    turntable_deg_s: float = Field(default=45.0, gt=0)


class GantryConfig(_Strict):
    """Geometry of the planar gantry plus pan/tilt head (paper fig. 9), mm and degrees.

    ``cop_offset_mm`` is the centre of projection's offset from the intersection of the pan
    and tilt axes, in the tilt body's frame (x right, y forward along the optical axis, z
    up at pan = tilt = 0). ``pan_axis_tilt_deg`` and ``tilt_axis_tilt_deg`` tip those axes
    away from nominal (rotations about world x then y, and about the camera's forward then
    up axis); ``camera_rotation_deg`` is the camera's mounting rotation in the tilt body
    (xyz Euler, degrees). All zero = the ideal rig of the paper.
    """

    standoff_mm: float = Field(default=500.0, gt=0)
    x_travel_mm: tuple[float, float] = (-500.0, 500.0)
    y_travel_mm: tuple[float, float] = (-250.0, 250.0)
    pan_range_deg: tuple[float, float] = (-80.0, 80.0)
    tilt_range_deg: tuple[float, float] = (-60.0, 60.0)
    turntable_range_deg: tuple[float, float] = (-400.0, 400.0)
    cop_offset_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    pan_axis_tilt_deg: tuple[float, float] = (0.0, 0.0)
    tilt_axis_tilt_deg: tuple[float, float] = (0.0, 0.0)
    camera_rotation_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    speed: JointSpeeds = JointSpeeds()
    #: Moving masses (kg), used only by the simulator's ``servo_dynamics`` effect.
    carriage_mass_kg: float = Field(default=2.0, gt=0)
    head_mass_kg: float = Field(default=0.5, gt=0)

    @field_validator("x_travel_mm", "y_travel_mm", "pan_range_deg", "tilt_range_deg",
                     "turntable_range_deg")
    @classmethod
    def _ordered(cls, v: tuple[float, float]) -> tuple[float, float]:
        if not v[0] < v[1]:
            raise ValueError(f"range must be [low, high] with low < high, got {list(v)}")
        return v


class CameraIntrinsics(_Strict):
    """Pinhole intrinsics in OpenCV's convention: pixel (0, 0) is the centre of the
    top-left pixel; ``cx = (width - 1) / 2`` is the image centre. Defaults to the centre."""

    width: int = Field(default=256, ge=8, le=8192)
    height: int = Field(default=256, ge=8, le=8192)
    fx: float = Field(default=300.0, gt=0)
    fy: float = Field(default=300.0, gt=0)
    cx: float | None = None
    cy: float | None = None

    @property
    def cx_px(self) -> float:
        return (self.width - 1) / 2.0 if self.cx is None else self.cx

    @property
    def cy_px(self) -> float:
        return (self.height - 1) / 2.0 if self.cy is None else self.cy


# -- devices (drivers) ---------------------------------------------------------------------
#: Unit suffixes a joint's keys may carry, by joint kind.
UNIT_SUFFIXES: dict[str, tuple[str, ...]] = {"mm": ("mm",), "rad": ("rad", "deg")}
#: Quantities of a joint: the key's stem and what follows the unit (``velocity_mm_s``).
_QUANTITIES: tuple[tuple[str, str], ...] = (
    ("limits", ""), ("travel", ""), ("tolerance", ""), ("velocity", "_s"),
    ("acceleration", "_s2"))
#: ``devices:`` keys from before units were named, and their replacement stem.
_OLD_KEYS = {"limits": "limits", "travel": "travel", "tolerance": "tolerance",
             "velocity": "velocity", "acceleration": "acceleration", "scale": "scale_per",
             "zero": "zero_counts"}
_DEG = math.pi / 180.0


def _unit_key(stem: str, unit: str) -> str:
    """``limits``, ``mm`` -> ``limits_mm``; ``velocity`` -> ``velocity_mm_s``; ``scale_per``
    -> ``scale_per_mm``."""
    tail = dict(_QUANTITIES).get(stem, "")
    return f"{stem}_{unit}{tail}"


Pair = tuple[float, float]


class JointConfig(_Strict):
    """One joint of ``devices:``. Quantity keys name their unit (see the module
    docstring): ``_mm`` keys for ``x``/``y``, ``_rad`` or ``_deg`` keys for the rotary
    joints. The properties (``limits``, ``travel``, ``tolerance``, ``velocity``,
    ``acceleration``, ``scale``, ``zero``) give them in the joint's unit (mm or rad).
    Fields a backend does not use must be left out."""

    backend: Literal["dynamixel", "modbus", "grbl"]
    port: str
    baud: int | None = None
    parity: Literal["N", "E", "O"] = "N"  # Modbus RTU framing
    id: int | None = Field(None, ge=0, le=252)
    axis: Literal["X", "Y", "Z"] | None = None
    zero_counts: float = 0.0
    direction: Literal[1, -1] = 1
    # linear joints (x, y): mm
    scale_per_mm: float | None = None
    limits_mm: Pair | None = None
    travel_mm: Pair | None = None
    tolerance_mm: float | None = Field(None, gt=0)
    velocity_mm_s: float | None = Field(None, gt=0)
    acceleration_mm_s2: float | None = Field(None, gt=0)
    # rotary joints (pan, tilt, turntable): rad or deg
    scale_per_rad: float | None = None
    scale_per_deg: float | None = None
    limits_rad: Pair | None = None
    limits_deg: Pair | None = None
    travel_rad: Pair | None = None
    travel_deg: Pair | None = None
    tolerance_rad: float | None = Field(None, gt=0)
    tolerance_deg: float | None = Field(None, gt=0)
    velocity_rad_s: float | None = Field(None, gt=0)
    velocity_deg_s: float | None = Field(None, gt=0)
    acceleration_rad_s2: float | None = Field(None, gt=0)
    acceleration_deg_s2: float | None = Field(None, gt=0)
    registers: dict[str, int] | None = None
    status_bits: dict[str, int] | None = None
    commands: dict[str, int] | None = None
    timeout_s: float = Field(0.3, gt=0)
    retries: int = Field(3, ge=0, le=20)

    def _given(self, stem: str) -> list[tuple[str, Any]]:
        """``(key, value)`` of every unit variant of ``stem`` the file gives."""
        out = []
        for unit in ("mm", "rad", "deg"):
            key = _unit_key(stem, unit)
            value = getattr(self, key)
            if value is not None:
                out.append((key, value))
        return out

    def _in_unit(self, stem: str) -> Any:
        given = self._given(stem)
        if not given:
            return None
        key, value = given[0]
        if not key.startswith(f"{stem}_deg"):
            return value
        if stem == "scale_per":  # per degree -> per radian
            return value / _DEG
        return tuple(v * _DEG for v in value) if isinstance(value, tuple) else value * _DEG

    @property
    def limits(self) -> Pair:
        """Soft limits ``(low, high)`` in the joint's unit (mm or rad)."""
        v = self._in_unit("limits")
        assert v is not None, "checked by DevicesConfig"
        return v

    @property
    def travel(self) -> Pair | None:
        """Mechanical travel in the joint's unit, when given."""
        return self._in_unit("travel")

    @property
    def tolerance(self) -> float | None:
        """In-position tolerance in the joint's unit, when given."""
        return self._in_unit("tolerance")

    @property
    def velocity(self) -> float | None:
        """Profile velocity, joint unit per second, when given."""
        return self._in_unit("velocity")

    @property
    def acceleration(self) -> float | None:
        """Profile acceleration, joint unit per second squared, when given."""
        return self._in_unit("acceleration")

    @property
    def scale(self) -> float:
        """Device units per joint unit (mm or rad)."""
        v = self._in_unit("scale_per")
        assert v is not None, "checked by DevicesConfig"
        return float(v)

    @property
    def zero(self) -> float:
        """The device reading (ticks, counts) at joint zero."""
        return self.zero_counts


class CameraConfig(_Strict):
    """The camera device (``devices.camera``)."""

    backend: Literal["opencv"]
    port: str | int
    width: int | None = Field(None, ge=1)
    height: int | None = Field(None, ge=1)
    fps: float = Field(30.0, gt=0)
    exposure_s: float | None = Field(None, gt=0)
    gain_db: float | None = None
    gain_scale: float = Field(1.0, gt=0)
    fourcc: str | None = None
    buffers: int = Field(4, ge=1, le=32)


class SignalConfig(_Strict):
    """A light/relay on a Modbus ``coil``, or an interlock on a discrete ``input``."""

    backend: Literal["modbus"]
    port: str
    baud: int | None = None
    parity: Literal["N", "E", "O"] = "N"
    id: int = Field(ge=0, le=247)
    coil: int | None = Field(None, ge=0)
    input: int | None = Field(None, ge=0)


class DevicesConfig(_Strict):
    """``devices:``: every joint, the camera and the lights mapped to a backend. Checks
    across fields (ports shared by one backend, ids, register maps, limits inside travel)
    run at validation, each error at the line of the field it is about."""

    joints: dict[str, JointConfig]
    camera: CameraConfig | None = None
    lights: dict[str, SignalConfig] = Field(default_factory=dict)
    interlocks: dict[str, SignalConfig] = Field(default_factory=dict)

    def ports(self) -> set[str]:
        out = {j.port for j in self.joints.values()}
        out |= {s.port for s in (*self.lights.values(), *self.interlocks.values())}
        if self.camera is not None:
            out.add(str(self.camera.port))
        return out

    @model_validator(mode="before")
    @classmethod
    def _unit_keys(cls, data: Any) -> Any:
        """Old unitless keys and keys in another joint kind's unit, each at its key."""
        joints = data.get("joints") if isinstance(data, dict) else None
        if not isinstance(joints, dict):
            return data
        problems: list[tuple[tuple[str | int, ...], str, bool]] = []
        for name, j in joints.items():
            if name not in JOINTS or not isinstance(j, dict):
                continue  # reported by the checks after validation
            unit = joint_unit(name)
            units = UNIT_SUFFIXES[unit]
            kind = "linear" if unit == "mm" else "rotary"
            old: list[str] = []
            for key in map(str, j):
                loc = ("joints", name, key)
                if key in _OLD_KEYS:
                    old.append(key)
                    continue
                m = re.fullmatch(r"(limits|travel|tolerance|velocity|acceleration|scale_per)_"
                                 r"(mm|rad|deg)(_s2?)?", key)
                if m and m.group(2) not in units:
                    new = " or ".join(repr(_unit_key(m.group(1), u)) for u in units)
                    problems.append((loc, f"joint {name} is {kind} ({' or '.join(units)}): "
                                     f"did you mean {new}?", True))
            if old:  # one problem per joint, at its first old key
                renames = ", ".join(
                    ("zero_counts" if k == "zero" else
                     " or ".join(_unit_key(_OLD_KEYS[k], u) for u in units)) + f" for {k}"
                    for k in old)
                why = " (x and y in mm now, not m)" if unit == "mm" else ""
                problems.append((("joints", name, old[0]), f"old key{'s' * (len(old) > 1)} "
                                 f"(keys name their unit now): did you mean {renames}{why}?",
                                 True))
        if problems:
            raise FieldError(*problems)
        return data

    @model_validator(mode="after")
    def _consistent(self) -> DevicesConfig:
        _check_devices(self)
        return self


def _check_devices(c: DevicesConfig) -> None:
    """Cross-field checks; each raises :class:`FieldError` at the offending field."""

    def fail(loc: tuple[str | int, ...], msg: str) -> FieldError:
        return FieldError((loc, msg))

    for name in c.joints:
        if name not in JOINTS:
            raise fail(("joints", name), f"unknown joint {name!r}; joints are {', '.join(JOINTS)}")
    missing = [j for j in JOINTS if j not in c.joints]
    if missing:
        raise fail(("joints",), f"joint(s) {', '.join(missing)} not mapped to any device")
    backend_of_port: dict[str, tuple[str, str]] = {}
    ids: dict[tuple[str, str, str], str] = {}

    def claim_port(port: str, backend: str, who: str, loc: tuple[str, ...]) -> None:
        prev = backend_of_port.setdefault(port, (backend, who))
        if prev[0] != backend:
            raise fail((*loc, "port"), f"port {port!r} is already used by {prev[1]} with "
                       f"backend {prev[0]!r}")

    def claim_id(key: tuple[str, str, str], who: str, loc: tuple[str, ...], field: str) -> None:
        if key in ids:
            raise fail((*loc, field), f"{field} {key[2]} on {key[0]} port {key[1]!r} overlaps "
                       f"{ids[key]}")
        ids[key] = who

    for name, j in c.joints.items():
        loc = ("joints", name)
        who = f"joint {name}"
        unit = joint_unit(name)
        claim_port(j.port, j.backend, who, loc)
        for stem in ("limits", "travel", "tolerance", "velocity", "acceleration", "scale_per"):
            given = j._given(stem)
            if len(given) > 1:
                raise fail((*loc, given[1][0]), f"give one of {given[0][0]} and "
                           f"{given[1][0]} (one unit per quantity)")
            if not given and stem in ("limits", "scale_per"):
                raise fail(loc, f"needs {' or '.join(_unit_key(stem, u) for u in UNIT_SUFFIXES[unit])}")
        limits_key = j._given("limits")[0][0]
        lo, hi = j.limits
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise fail((*loc, limits_key), f"limits must be [low, high] with low < high, got "
                       f"{list(j._given('limits')[0][1])}")
        if j.scale == 0 or not math.isfinite(j.scale):
            raise fail((*loc, j._given("scale_per")[0][0]), "scale must be non-zero")
        travel = j.travel
        travel_key = j._given("travel")[0][0] if j.travel is not None else f"travel_{unit}"
        if j.backend == "dynamixel":
            if j.id is None:
                raise fail(loc, "a dynamixel joint needs an id")
            claim_id(("dynamixel", j.port, str(j.id)), who, loc, "id")
            # The servo's own position range bounds the travel.
            ends = sorted((t - j.zero) / (j.direction * j.scale) for t in DXL_TICKS)
            servo_travel = (ends[0], ends[1])
            travel = travel or servo_travel
            if travel[0] < servo_travel[0] - 1e-9 or travel[1] > servo_travel[1] + 1e-9:
                raise fail((*loc, travel_key), f"travel {[round(t, 6) for t in travel]} {unit} "
                           f"exceeds the servo's 0..4095 tick range [{servo_travel[0]:.4f}, "
                           f"{servo_travel[1]:.4f}] {unit}")
        elif j.backend == "modbus":
            if j.id is None:
                raise fail(loc, "a modbus joint needs an id (unit)")
            claim_id(("modbus", j.port, str(j.id)), who, loc, "id")
            if j.registers is None:
                raise fail(loc, f"a modbus joint needs registers: {', '.join(REQUIRED_REGISTERS)}")
            regs = j.registers
            absent = [r for r in REQUIRED_REGISTERS if r not in regs]
            if absent:
                raise fail((*loc, "registers"), f"missing register(s) {', '.join(absent)}")
            unknown = [r for r in regs if r not in (*REQUIRED_REGISTERS, *OPTIONAL_REGISTERS)]
            if unknown:
                raise fail((*loc, "registers", unknown[0]), f"unknown register {unknown[0]!r}")
            used: dict[int, str] = {}
            for reg, addr in regs.items():
                for a in ((addr, addr + 1) if reg in ("target", "actual") else (addr,)):
                    if a in used:
                        raise fail((*loc, "registers", reg),
                                   f"register {reg} at {addr} overlaps {used[a]}")
                    used[a] = reg
            for key, allowed in (("status_bits", STATUS_BITS), ("commands", COMMANDS)):
                bad = [k for k in (getattr(j, key) or {}) if k not in allowed]
                if bad:
                    raise fail((*loc, key, bad[0]), f"unknown {key} entry {bad[0]!r} "
                               f"(have {', '.join(allowed)})")
        elif j.backend == "grbl":
            if j.axis is None:
                raise fail(loc, "a grbl joint needs an axis (X/Y/Z)")
            claim_id(("grbl", j.port, j.axis), who, loc, "axis")
        if travel is not None and (lo < travel[0] or hi > travel[1]):
            raise fail((*loc, limits_key), f"limits {[round(t, 6) for t in j.limits]} {unit} "
                       f"are outside the travel {[round(t, 6) for t in travel]} {unit}")
    for group in ("lights", "interlocks"):
        field = "coil" if group == "lights" else "input"
        for name, s in getattr(c, group).items():
            loc = (group, name)
            who = f"{group[:-1]} {name}"
            claim_port(s.port, s.backend, who, loc)
            addr = getattr(s, field)
            if addr is None:
                raise fail(loc, f"needs a {field} address")
            claim_id((f"modbus-{field}", s.port, f"{s.id}/{addr}"), who, loc, field)


# -- the whole file ------------------------------------------------------------------------
class RigFile(_Strict):
    """A rig file, all sections (see the module docstring for units and frames)."""

    gantry: GantryConfig = GantryConfig()
    camera: CameraIntrinsics = CameraIntrinsics()
    devices: DevicesConfig | None = None


def load_rig_file(path: str | Path) -> RigFile:
    """Read and check every section of the rig file at ``path``; problems raise
    :class:`RigFileError` (``file:line:column: field: message``), an unreadable file its
    ``OSError``."""
    return load_yaml_model(path, RigFile, error=RigFileError)


def joint_unit(name: str) -> Literal["mm", "rad"]:
    """The unit of joint ``name`` at every public boundary: mm for the linear joints
    ``x``/``y``, rad for ``pan``, ``tilt`` and ``turntable``."""
    return "mm" if name in LINEAR_JOINTS else "rad"

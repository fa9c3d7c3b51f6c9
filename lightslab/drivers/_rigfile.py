"""The ``devices:`` section of a rig file (``configs/rigs/*.yaml``): which backend, port,
id, register map, unit scale and limits drive every joint, the camera and the lights.

Units: ``limits`` (soft limits), ``travel`` (hard travel, limit switch to limit switch),
``tolerance``, ``velocity`` and ``acceleration`` are SI — metres (m/s, m/s^2) for ``x`` and
``y``, radians for ``pan``, ``tilt`` and ``turntable``. ``scale`` is device units per SI
unit: Dynamixel ticks per radian, Modbus counts per metre or radian, GRBL millimetres per
metre (or degrees per radian). ``zero`` is the device reading at joint zero (ticks, counts).

A ``port`` of the form ``twin:NAME`` names a simulated device that ``lightslab rig check``
(or a test) starts and substitutes; a real rig gives device paths (``/dev/ttyUSB0``),
``tcp://HOST:PORT`` for Modbus TCP, or a camera index.

Errors are :class:`~lightslab.drivers.RigFileError` whose message starts ``file:line:``,
using the YAML node marks of the offending key.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from ._errors import RigFileError

JOINTS: tuple[str, ...] = ("x", "y", "pan", "tilt", "turntable")
LINEAR_JOINTS = ("x", "y")
AXIS_BACKENDS = ("dynamixel", "modbus", "grbl")
REQUIRED_REGISTERS = ("target", "command", "status", "actual")
OPTIONAL_REGISTERS = ("alarm_code", "model", "firmware")
STATUS_BITS = ("in_position", "alarm", "homed", "moving", "limit")
COMMANDS = ("move", "home", "reset", "stop")
DXL_TICKS = (0, 4095)  # X-series position mode range


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class JointConfig(_Strict):
    """One joint. Fields a backend does not use must be left out."""

    backend: Literal["dynamixel", "modbus", "grbl"]
    port: str
    baud: int | None = None
    parity: Literal["N", "E", "O"] = "N"  # Modbus RTU framing
    id: int | None = Field(None, ge=0, le=252)
    axis: Literal["X", "Y", "Z"] | None = None
    scale: float
    zero: float = 0.0
    direction: Literal[1, -1] = 1
    limits: tuple[float, float]
    travel: tuple[float, float] | None = None
    tolerance: float | None = Field(None, gt=0)
    velocity: float | None = Field(None, gt=0)
    acceleration: float | None = Field(None, gt=0)
    registers: dict[str, int] | None = None
    status_bits: dict[str, int] | None = None
    commands: dict[str, int] | None = None
    timeout_s: float = Field(0.3, gt=0)
    retries: int = Field(3, ge=0, le=20)


class CameraConfig(_Strict):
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
    joints: dict[str, JointConfig]
    camera: CameraConfig | None = None
    lights: dict[str, SignalConfig] = Field(default_factory=dict)
    interlocks: dict[str, SignalConfig] = Field(default_factory=dict)


class _RigDevicesFile(BaseModel):
    model_config = ConfigDict(extra="ignore", frozen=True)
    devices: DevicesConfig


class RigDevices:
    """A validated ``devices:`` section plus where it came from (for error lines)."""

    def __init__(self, config: DevicesConfig, path: Path, root: yaml.Node | None) -> None:
        self.config = config
        self.path = path
        self._root = root

    @property
    def joints(self) -> dict[str, JointConfig]:
        return self.config.joints

    def line(self, *loc: str | int) -> int | None:
        return _line_of(self._root, loc)

    def ports(self) -> set[str]:
        c = self.config
        out = {j.port for j in c.joints.values()}
        out |= {s.port for s in (*c.lights.values(), *c.interlocks.values())}
        if c.camera is not None:
            out.add(str(c.camera.port))
        return out


def _line_of(root: yaml.Node | None, loc: tuple[str | int, ...]) -> int | None:
    """1-based line of the deepest YAML node along ``loc`` (keys and list indices)."""
    node = root
    line = node.start_mark.line + 1 if node is not None else None
    for key in loc:
        if isinstance(node, yaml.MappingNode):
            for k, v in node.value:
                if isinstance(k, yaml.ScalarNode) and k.value == str(key):
                    line = k.start_mark.line + 1
                    node = v
                    break
            else:
                return line
        elif isinstance(node, yaml.SequenceNode) and isinstance(key, int) \
                and 0 <= key < len(node.value):
            node = node.value[key]
            line = node.start_mark.line + 1
        else:
            return line
    return line


def _fail(path: Path, line: int | None, message: str) -> RigFileError:
    return RigFileError(f"{path}:{line if line is not None else 1}: {message}")


def load_rig_devices(path: str | Path) -> RigDevices:
    """Load and check the ``devices:`` section of the rig file at ``path``."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: rig file not found") from None
    try:
        root = yaml.compose(text)
        data: Any = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = mark.line + 1 if mark is not None else None
        raise _fail(path, line, f"not valid YAML: {exc}") from None
    if not isinstance(data, dict) or "devices" not in data:
        raise _fail(path, 1, "no top-level 'devices:' section")
    try:
        parsed = _RigDevicesFile.model_validate(data)
    except ValidationError as exc:
        msgs = []
        first_line: int | None = None
        for err in exc.errors():
            loc = tuple(err["loc"])
            line = _line_of(root, loc)
            first_line = first_line or line
            where = ".".join(str(p) for p in loc)
            msg = err["msg"]
            if err["type"] == "literal_error" and loc and loc[-1] == "backend":
                msg = f"unknown backend {err.get('input')!r} ({msg})"
            msgs.append(f"{path}:{line}: {where}: {msg}")
        raise RigFileError("\n".join(msgs)) from None
    rig = RigDevices(parsed.devices, path, root)
    _check(rig)
    return rig


def _check(rig: RigDevices) -> None:
    """Cross-field checks pydantic cannot express, each naming its line."""
    c, path = rig.config, rig.path
    for name in c.joints:
        if name not in JOINTS:
            raise _fail(path, rig.line("devices", "joints", name),
                        f"unknown joint {name!r}; joints are {', '.join(JOINTS)}")
    missing = [j for j in JOINTS if j not in c.joints]
    if missing:
        raise _fail(path, rig.line("devices", "joints"),
                    f"joint(s) {', '.join(missing)} not mapped to any device")
    backend_of_port: dict[str, tuple[str, str]] = {}
    ids: dict[tuple[str, str, str], str] = {}

    def claim_port(port: str, backend: str, who: str, loc: tuple[str, ...]) -> None:
        prev = backend_of_port.setdefault(port, (backend, who))
        if prev[0] != backend:
            raise _fail(path, rig.line(*loc, "port"),
                        f"{who}: port {port!r} is already used by {prev[1]} with backend "
                        f"{prev[0]!r}")

    def claim_id(key: tuple[str, str, str], who: str, loc: tuple[str, ...], field: str) -> None:
        if key in ids:
            raise _fail(path, rig.line(*loc, field),
                        f"{who}: {field} {key[2]} on {key[0]} port {key[1]!r} overlaps "
                        f"{ids[key]}")
        ids[key] = who

    for name, j in c.joints.items():
        loc = ("devices", "joints", name)
        who = f"joint {name}"
        claim_port(j.port, j.backend, who, loc)
        lo, hi = j.limits
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise _fail(path, rig.line(*loc, "limits"), f"{who}: limits must be [low, high] "
                        f"with low < high, got {list(j.limits)}")
        if j.scale == 0 or not math.isfinite(j.scale):
            raise _fail(path, rig.line(*loc, "scale"), f"{who}: scale must be non-zero")
        travel = j.travel
        if j.backend == "dynamixel":
            if j.id is None:
                raise _fail(path, rig.line(*loc), f"{who}: a dynamixel joint needs an id")
            claim_id(("dynamixel", j.port, str(j.id)), who, loc, "id")
            # The servo's own position range bounds the travel.
            ends = sorted((t - j.zero) / (j.direction * j.scale) for t in DXL_TICKS)
            servo_travel = (ends[0], ends[1])
            travel = travel or servo_travel
            if travel[0] < servo_travel[0] - 1e-9 or travel[1] > servo_travel[1] + 1e-9:
                raise _fail(path, rig.line(*loc, "travel"), f"{who}: travel {list(travel)} "
                            f"rad exceeds the servo's 0..4095 tick range "
                            f"[{servo_travel[0]:.4f}, {servo_travel[1]:.4f}] rad")
        elif j.backend == "modbus":
            if j.id is None:
                raise _fail(path, rig.line(*loc), f"{who}: a modbus joint needs an id (unit)")
            claim_id(("modbus", j.port, str(j.id)), who, loc, "id")
            regs = j.registers or {}
            if j.registers is None:
                raise _fail(path, rig.line(*loc), f"{who}: a modbus joint needs registers: "
                            f"{', '.join(REQUIRED_REGISTERS)}")
            absent = [r for r in REQUIRED_REGISTERS if r not in regs]
            if absent:
                raise _fail(path, rig.line(*loc, "registers"),
                            f"{who}: missing register(s) {', '.join(absent)}")
            unknown = [r for r in regs if r not in (*REQUIRED_REGISTERS, *OPTIONAL_REGISTERS)]
            if unknown:
                raise _fail(path, rig.line(*loc, "registers", unknown[0]),
                            f"{who}: unknown register {unknown[0]!r}")
            used: dict[int, str] = {}
            for reg, addr in regs.items():
                for a in ((addr, addr + 1) if reg in ("target", "actual") else (addr,)):
                    if a in used:
                        raise _fail(path, rig.line(*loc, "registers", reg),
                                    f"{who}: register {reg} at {addr} overlaps {used[a]}")
                    used[a] = reg
            for key, allowed in (("status_bits", STATUS_BITS), ("commands", COMMANDS)):
                bad = [k for k in (getattr(j, key) or {}) if k not in allowed]
                if bad:
                    raise _fail(path, rig.line(*loc, key, bad[0]),
                                f"{who}: unknown {key} entry {bad[0]!r} "
                                f"(have {', '.join(allowed)})")
        elif j.backend == "grbl":
            if j.axis is None:
                raise _fail(path, rig.line(*loc), f"{who}: a grbl joint needs an axis (X/Y/Z)")
            claim_id(("grbl", j.port, j.axis), who, loc, "axis")
        if travel is not None and (lo < travel[0] or hi > travel[1]):
            raise _fail(path, rig.line(*loc, "limits"),
                        f"{who}: limits {list(j.limits)} are outside the travel "
                        f"{[round(t, 6) for t in travel]}")
    for group in ("lights", "interlocks"):
        field = "coil" if group == "lights" else "input"
        for name, s in getattr(c, group).items():
            loc = ("devices", group, name)
            who = f"{group[:-1]} {name}"
            claim_port(s.port, s.backend, who, loc)
            addr = getattr(s, field)
            if addr is None:
                raise _fail(path, rig.line(*loc), f"{who}: needs a {field} address")
            claim_id((f"modbus-{field}", s.port, f"{s.id}/{addr}"), who, loc, field)


def joint_unit(name: str) -> Literal["m", "rad"]:
    return "m" if name in LINEAR_JOINTS else "rad"

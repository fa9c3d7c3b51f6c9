"""Rig, scene and recipe files: pydantic models loaded from YAML.

Units and frames
----------------
* YAML lengths are in **millimetres** (``*_mm``), angles in **degrees** (``*_deg``). The
  MJCF generator converts to MuJoCo's SI units (metres, radians); the light-field layer
  (slabs, :class:`~lightslab.lightfield.PinholeCamera` translations) stays in mm.
* **World frame** (MuJoCo's): z up; the turntable axis is the world z axis and the object
  centre is the world origin. The gantry plane is the vertical plane
  ``y = -standoff_mm``: gantry joint ``x`` moves the carriage along world +x, gantry joint
  ``y`` moves it *up* (world +z). At pan = tilt = 0 the camera looks along world +y at the
  object, image right = world +x, image down = world -z.
* Errors name the file and, where the YAML has one, the line (``file:line: message``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator


class ConfigError(ValueError):
    """A rig/scene/recipe file that cannot be used; the message says ``file:line``."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


# -- rig ---------------------------------------------------------------------------------
class JointSpeeds(_Strict):
    """Slew speeds of the kinematic motion profile (and the servo's velocity ceiling)."""

    x_mm_s: float = Field(default=200.0, gt=0)
    y_mm_s: float = Field(default=200.0, gt=0)
    pan_deg_s: float = Field(default=90.0, gt=0)
    tilt_deg_s: float = Field(default=90.0, gt=0)
    turntable_deg_s: float = Field(default=45.0, gt=0)


class GantryConfig(_Strict):
    """Geometry of the planar gantry plus pan/tilt head (paper fig. 9).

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
    #: Moving masses (kg) and rotor inertias, used only by the ``servo_dynamics`` effect.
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


class RigConfig(BaseModel):
    """``configs/rigs/*.yaml``. Unknown top-level keys (e.g. the drivers' ``devices:``)
    are ignored; inside ``gantry``/``camera`` every key is checked."""

    model_config = ConfigDict(extra="ignore", frozen=True)
    gantry: GantryConfig = GantryConfig()
    camera: CameraIntrinsics = CameraIntrinsics()


# -- scene -------------------------------------------------------------------------------
TextureKind = Literal["checker", "noise", "stripes", "rings", "grid", "image", "chessboard"]


class TextureConfig(_Strict):
    """A procedural (or file) texture. ``cells`` sets the checker/grid/stripe frequency
    across the texture; ``noise`` is band-limited multi-octave value noise, rich in the
    high frequencies that show aliasing and parallax."""

    kind: TextureKind = "checker"
    size_px: int = Field(default=512, ge=8, le=4096)
    cells: int = Field(default=8, ge=1)
    rgb1: tuple[float, float, float] = (0.9, 0.9, 0.9)
    rgb2: tuple[float, float, float] = (0.1, 0.1, 0.1)
    seed: int = 0
    path: str | None = None  # kind: image; relative to the scene file


ObjectKind = Literal["box", "sphere", "cylinder", "capsule", "ellipsoid", "card", "mesh", "board"]


class ObjectConfig(_Strict):
    """One object. ``pos_mm``/``euler_deg`` are in the turntable frame (object centre at
    the origin) when ``on_turntable`` (default), else in the world frame.

    ``size_mm`` follows MuJoCo's geom sizes: box half-extents (3), sphere radius (1),
    cylinder/capsule radius and half-length (2), ellipsoid radii (3). A ``card`` (and a
    ``board``) is a flat textured rectangle, ``size_mm = [width, height]``, facing -y (the
    gantry) at zero rotation, with its texture upright; a ``board`` is a card printed with
    the calibration layer's ChArUco board (see ``SimRig.board_pose``; boards take
    ``euler_deg``, not ``zaxis``). ``mesh`` loads ``mesh_path`` (OBJ, STL, PLY; relative to
    the scene file; file units are mm times ``mesh_scale``). ``emission`` 1 makes
    the object self-lit (markers), 0 lit only by the scene's lights."""

    name: str | None = None
    kind: ObjectKind = "box"
    pos_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    euler_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    zaxis: tuple[float, float, float] | None = None  # instead of euler_deg: the geom's z axis
    size_mm: tuple[float, ...] = (50.0, 50.0, 50.0)
    rgba: tuple[float, float, float, float] = (0.8, 0.8, 0.8, 1.0)
    texture: TextureConfig | None = None
    texrepeat: tuple[float, float] = (1.0, 1.0)
    emission: float = Field(default=0.0, ge=0)
    specular: float = Field(default=0.2, ge=0, le=1)
    mesh_path: str | None = None
    mesh_scale: float = Field(default=1.0, gt=0)
    on_turntable: bool = True
    #: kind board: a ChArUco board (``lightslab.calibration.BoardSpec`` keywords, or a
    #: ``board.yaml`` path); its printed size, margins included, replaces ``size_mm``.
    board: dict[str, Any] | None = None
    board_yaml: str | None = None


class LightConfig(_Strict):
    """A spotlight on the light hub (turntable frame, so it rotates with the object, paper
    fig. 10). ``diffuse`` is the light's intensity (0..1 per channel)."""

    pos_mm: tuple[float, float, float] = (300.0, -600.0, 600.0)
    target_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    diffuse: float = Field(default=0.7, ge=0)
    specular: float = Field(default=0.2, ge=0)
    castshadow: bool = False
    on_turntable: bool = True


class SlabPlacement(_Strict):
    """Where ``render-slab`` puts its slab (world frame, mm). The uv plane is the gantry
    plane: the rectangle of camera centres over ``uv_x_mm`` x ``uv_y_mm`` of carriage travel
    (default the rig's full travel). The st plane passes through the object centre (the
    world origin), parallel to the gantry plane, ``st_size_mm`` wide and high."""

    uv_x_mm: tuple[float, float] | None = None
    uv_y_mm: tuple[float, float] | None = None
    st_size_mm: tuple[float, float] = (250.0, 250.0)
    st_centre_mm: tuple[float, float] = (0.0, 0.0)  # (x, z) of the st centre


class EffectConfig(BaseModel):
    """One entry of ``effects:``; ``name`` picks the stage, other keys are its parameters
    (checked by the stage's own model)."""

    model_config = ConfigDict(extra="allow", frozen=True)
    name: str


class SceneConfig(_Strict):
    """``configs/scenes/*.yaml``: what stands on the turntable, the lights, the slab
    placement and the effects (an effect not listed is never simulated)."""

    name: str = "scene"
    background_rgb: tuple[float, float, float] = (0.0, 0.0, 0.0)
    headlight: float = Field(default=0.0, ge=0, le=1)
    ambient: float = Field(default=0.1, ge=0, le=1)
    surround: bool = True
    diffuser: bool = False
    platter_z_mm: float | None = -100.0  # top of the turntable platter; null: none
    lights: list[LightConfig] = Field(default_factory=lambda: [LightConfig()])
    objects: list[ObjectConfig] = Field(default_factory=list)
    slab: SlabPlacement = SlabPlacement()
    effects: list[EffectConfig] = Field(default_factory=list)
    seed: int = 0


class RecipeConfig(BaseModel):
    """``configs/recipes/*.yaml``: a scan recipe. ``render-slab --recipe`` uses its slab
    placement, sample counts and turntable orientations (one slab per orientation)."""

    model_config = ConfigDict(extra="ignore", frozen=True)
    uv_samples: tuple[int, int] = (16, 16)
    st_samples: tuple[int, int] = (256, 256)
    slab: SlabPlacement | None = None
    turntable_deg: list[float] = Field(default_factory=lambda: [0.0])


# -- loading -----------------------------------------------------------------------------
def _node_line(node: yaml.Node | None, loc: tuple[int | str, ...]) -> int | None:
    """1-based line of the YAML node at pydantic's error location ``loc``."""
    line = node.start_mark.line + 1 if node is not None else None
    for key in loc:
        if isinstance(node, yaml.MappingNode):
            nxt = None
            for k, v in node.value:
                if k.value == key:
                    nxt = v
                    line = k.start_mark.line + 1
                    break
            node = nxt
        elif isinstance(node, yaml.SequenceNode) and isinstance(key, int):
            node = node.value[key] if key < len(node.value) else None
            if node is not None:
                line = node.start_mark.line + 1
        else:
            break
        if node is None:
            break
        line = node.start_mark.line + 1
    return line


def read_yaml(path: str | Path) -> tuple[Any, yaml.Node | None]:
    """Parsed YAML and its node tree (for line numbers); errors say ``file:line``."""
    p = Path(path)
    try:
        text = p.read_text()
    except FileNotFoundError as exc:
        raise ConfigError(f"{p}: no such file") from exc
    try:
        node = yaml.compose(text, Loader=yaml.SafeLoader)
        data = yaml.safe_load(text)
    except yaml.MarkedYAMLError as exc:
        line = exc.problem_mark.line + 1 if exc.problem_mark else 0
        raise ConfigError(f"{p}:{line}: not valid YAML ({exc.problem})") from exc
    return ({} if data is None else data), node


def validate_yaml[M: BaseModel](model: type[M], data: Any, node: yaml.Node | None,
                                source: str) -> M:
    """``model.model_validate(data)`` with errors as ``source:line: field: message``."""
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        lines = []
        for err in exc.errors():
            loc = tuple(err["loc"])
            line = _node_line(node, loc)
            where = f"{source}:{line}" if line else source
            field = ".".join(str(k) for k in loc) or "(top level)"
            lines.append(f"{where}: {field}: {err['msg']}")
        raise ConfigError("\n".join(lines)) from exc


def load_rig(path: str | Path) -> RigConfig:
    data, node = read_yaml(path)
    return validate_yaml(RigConfig, data, node, str(path))


def load_scene(path: str | Path) -> SceneConfig:
    data, node = read_yaml(path)
    scene = validate_yaml(SceneConfig, data, node, str(path))
    # Relative texture/mesh paths are relative to the scene file.
    base = Path(path).resolve().parent
    objects = []
    for obj in scene.objects:
        upd: dict[str, Any] = {}
        if obj.mesh_path is not None and not Path(obj.mesh_path).is_absolute():
            upd["mesh_path"] = str(base / obj.mesh_path)
        if obj.board_yaml is not None and not Path(obj.board_yaml).is_absolute():
            upd["board_yaml"] = str(base / obj.board_yaml)
        tex = obj.texture
        if tex is not None and tex.path and not Path(tex.path).is_absolute():
            upd["texture"] = tex.model_copy(update={"path": str(base / tex.path)})
        objects.append(obj.model_copy(update=upd) if upd else obj)
    scene = scene.model_copy(update={"objects": objects})
    # Effect parameters are checked now, so a typo fails at load time with its line.
    from ._effects import check_effects

    check_effects(scene, node, str(path))
    return scene


def load_recipe(path: str | Path) -> RecipeConfig:
    data, node = read_yaml(path)
    return validate_yaml(RecipeConfig, data, node, str(path))

"""Scene and recipe files (and the rig file's schema, re-exported from the core): pydantic
models loaded from YAML through :func:`lightslab.lightfield.load_yaml_model`.

Units and frames
----------------
* YAML lengths are in **millimetres** (``*_mm``), angles in **degrees** (``*_deg``). The
  MJCF generator converts to MuJoCo's SI units (metres, radians) privately; the
  light-field layer (slabs, :class:`~lightslab.lightfield.PinholeCamera` translations)
  stays in mm.
* **World frame** (MuJoCo's): z up; the turntable axis is the world z axis and the object
  centre is the world origin. The gantry plane is the vertical plane
  ``y = -standoff_mm``: gantry joint ``x`` moves the carriage along world +x, gantry joint
  ``y`` moves it *up* (world +z). At pan = tilt = 0 the camera looks along world +y at the
  object, image right = world +x, image down = world -z.
* Errors (:class:`ConfigError`, or the core's ``RigFileError`` for rig files) name the
  file, line and column (``file:line:column: field: message``); unknown keys anywhere are
  errors at their line.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from lightslab.lightfield import (
    CameraIntrinsics,
    FieldError,
    GantryConfig,
    JointSpeeds,
    RigFile,
    load_rig_file,
    load_yaml_model,
    parse_yaml_model,
)

from ._effects import EffectConfig, effect_problems
from ._errors import ConfigError

__all__ = [
    "SIZE_VALUES",
    "AimSpec",
    "CalibrationSpec",
    "CameraIntrinsics",
    "CameraSpec",
    "ConfigError",
    "EffectConfig",
    "GantryConfig",
    "JointSpeeds",
    "LightConfig",
    "ObjectConfig",
    "ObjectKind",
    "Recipe",
    "RecipeConfig",
    "ReprojectionFilter",
    "ReprojectionSpec",
    "RigConfig",
    "SceneConfig",
    "SettleSpec",
    "SlabPlacement",
    "SlabSpec",
    "TextureConfig",
    "TextureKind",
    "load_recipe",
    "load_rig",
    "load_scene",
    "resolve_recipe_paths",
]

#: The rig file (all sections: ``gantry``, ``camera``, ``devices``); one schema for every
#: reader, defined in the core (:class:`lightslab.lightfield.RigFile`).
RigConfig = RigFile


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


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
#: How many ``size_mm`` values each kind reads (MuJoCo's geom sizes; 0: the mesh's own).
SIZE_VALUES: dict[str, int] = {"box": 3, "sphere": 1, "cylinder": 2, "capsule": 2,
                               "ellipsoid": 3, "card": 2, "board": 2, "mesh": 0}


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

    @model_validator(mode="after")
    def _sizes(self) -> ObjectConfig:
        need = SIZE_VALUES[self.kind]
        if need and len(self.size_mm) < need:
            raise FieldError((("size_mm",), f"kind {self.kind} needs {need} size_mm values, "
                              f"got {len(self.size_mm)}"))
        if any(not s > 0 for s in self.size_mm[:need or None]):
            raise FieldError((("size_mm",), f"sizes must be positive, got {list(self.size_mm)}"))
        if self.kind == "mesh" and not self.mesh_path:
            raise FieldError((("kind",), "kind mesh needs mesh_path"))
        if self.board is not None:
            from lightslab.calibration import BoardSpec

            kw = dict(self.board)
            if "squares" in kw:
                kw["squares"] = tuple(kw["squares"])
            try:
                BoardSpec(**kw)
            except (TypeError, ValueError) as exc:
                raise FieldError((("board",), f"bad board keywords ({exc})")) from None
        return self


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

    @field_validator("st_size_mm")
    @classmethod
    def _positive_st(cls, v: tuple[float, float]) -> tuple[float, float]:
        if not (v[0] > 0 and v[1] > 0):
            raise ValueError(f"st size must be positive, got {list(v)}")
        return v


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

    @field_validator("effects")
    @classmethod
    def _effects_known(cls, v: list[EffectConfig]) -> list[EffectConfig]:
        # Each stage's own model checks its parameters now, so a typo fails at load time
        # at its line.
        problems = effect_problems(v)
        if problems:
            raise FieldError(*problems)
        return v


# -- recipe --------------------------------------------------------------------------------
#: Filters of the keystone reprojection (``lightslab.calibration.FILTERS``).
ReprojectionFilter = Literal["nearest", "bilinear", "bicubic", "lanczos4", "area"]


class SlabSpec(SlabPlacement):
    """Slab placement (mm). uv: carriage travel from home; st: through the object centre.

    A recipe's placement always has both uv ranges (default 800 x 400 mm about home),
    where a scene's may leave them to the rig's full travel."""

    uv_x_mm: tuple[float, float] = Field(default=(-400.0, 400.0),
                                         description="carriage x travel of the uv samples (mm)")
    uv_y_mm: tuple[float, float] = Field(default=(-200.0, 200.0),
                                         description="carriage y travel (up) of the uv samples (mm)")
    st_size_mm: tuple[float, float] = Field(default=(250.0, 250.0),
                                            description="width, height of the st plane (mm)")
    st_centre_mm: tuple[float, float] = Field(
        default=(0.0, 0.0), description="(x, up) offset of the st centre from the object centre")

    @field_validator("uv_x_mm", "uv_y_mm")
    @classmethod
    def _ordered(cls, v: tuple[float, float]) -> tuple[float, float]:
        if not v[0] <= v[1]:
            raise ValueError(f"range must be [low, high] with low <= high, got {list(v)}")
        return v


class AimSpec(_Strict):
    """``object_centre``: pan/tilt point the optical axis at ``target_mm`` (world frame)
    from every uv sample, as the paper's gantry does; ``fixed``: pan = tilt = 0 (a camera
    that looks straight at the plane; keystone reprojection still applies)."""

    policy: Literal["object_centre", "fixed"] = Field(
        default="object_centre", description="object_centre: aim pan/tilt at target_mm; fixed: 0, 0")
    target_mm: tuple[float, float, float] = Field(
        default=(0.0, 0.0, 0.0), description="aim point, world frame (mm)")


class CameraSpec(_Strict):
    """Capture settings sent to the camera before the scan."""

    exposure_s: float = Field(default=0.01, gt=0, le=10, description="exposure time (s)")
    gain_db: float = Field(default=0.0, ge=0, le=48, description="analogue gain (dB)")
    timeout_s: float = Field(default=5.0, gt=0, description="one capture, wall time")


class SettleSpec(_Strict):
    """After a move: each joint read back within its tolerance of the target (the rig
    file's, or these when given: mm for x/y, degrees for the rotary joints), then
    ``dwell_s`` (simulated time on a sim rig) before the exposure starts."""

    dwell_s: float = Field(default=0.0, ge=0, le=60,
                           description="wait after settling, before the exposure (s)")
    timeout_s: float = Field(default=30.0, gt=0, description="one move, wall time")
    tolerance_mm: float | None = Field(default=None, gt=0,
                                       description="x/y read-back tolerance (mm); default: rig file")
    tolerance_deg: float | None = Field(default=None, gt=0,
                                        description="rotary read-back tolerance (deg); default: rig file")


class ReprojectionSpec(_Strict):
    """Keystone reprojection of each capture onto the st grid (paper section 3.2)."""

    filter: ReprojectionFilter = Field(
        default="area", description="nearest, bilinear, bicubic, lanczos4 or area")
    workers: int = Field(default=2, ge=1, le=32, description="worker threads overlapping motion")


class CalibrationSpec(_Strict):
    """Section of a ``kind: calibration`` recipe: the board, the pose sets, the lens model.

    The lens set (planned from the rig's camera as a pinhole guess, or ``lens_poses`` from
    ``lightslab calibrate plan --lens``), the lens fit, then the gantry set (planned with
    the fitted lens, or ``gantry_poses``) and the gantry fit.
    ``lens``: an existing ``.cameramodel`` skips the lens set. Paths are relative to the
    recipe file; lengths in mm."""

    board: str = Field(description="board.yaml of the board on the turntable")
    lens: str | None = Field(default=None, description="a fitted .cameramodel: no lens set")
    lens_poses: str | None = Field(default=None, description="lens pose file (calibrate plan --lens)")
    n_lens_poses: int = Field(default=30, ge=6, le=500, description="lens poses to plan")
    lens_model: str = Field(default="opencv8", description="mrcal model: opencv8, splined, ...")
    gantry_poses: str | None = Field(default=None, description="gantry pose file (calibrate plan)")
    n_gantry_poses: int = Field(default=30, ge=8, le=500, description="gantry poses to plan")
    x_travel_mm: tuple[float, float] = Field(default=(-400.0, 400.0),
                                             description="carriage x range of the poses (mm)")
    y_travel_mm: tuple[float, float] = Field(default=(-200.0, 200.0),
                                             description="carriage y range of the poses (mm)")
    seed: int = Field(default=0, description="pose planner seed")


class Recipe(_Strict):
    """A scan recipe (see the module docstring for units and frames)."""

    kind: Literal["light_field", "calibration"] = Field(
        default="light_field", description="light_field: a scan into a store; calibration: "
        "board poses, then the lens and gantry fits")
    name: str = Field(default="scan", pattern=r"^[A-Za-z0-9][A-Za-z0-9._-]*$", max_length=64,
                      description="short name: part of the scan id and the default output")
    description: str = Field(default="", description="free text")
    uv_samples: tuple[int, int] = Field(default=(16, 16), description="NU, NV camera positions")
    st_samples: tuple[int, int] = Field(default=(256, 256), description="NS, NT st samples")
    turntable_deg: list[float] = Field(
        default_factory=lambda: [0.0, 90.0, 180.0, 270.0], min_length=1, max_length=64,
        description="object orientations, one slab each")
    slab: SlabSpec = SlabSpec()
    aim: AimSpec = AimSpec()
    camera: CameraSpec = CameraSpec()
    settle: SettleSpec = SettleSpec()
    reprojection: ReprojectionSpec = ReprojectionSpec()
    order: Literal["serpentine", "raster"] = Field(
        default="serpentine", description="serpentine: alternate directions row by row")
    output: str = Field(default="{name}-{id}.lf", description=(
        "store path; {name} and {id} are replaced; relative paths are under the daemon's "
        "STATE_DIR/scans"))
    scene: str | None = Field(default=None, description=(
        "simulated rigs: the scene the twins show (relative to the recipe file)"))
    keep_raw: bool = Field(default=True, description="keep raw captures with sidecars")
    calibration: CalibrationSpec | None = Field(default=None, description="kind: calibration")

    @model_validator(mode="after")
    def _kind(self) -> Recipe:
        if self.kind == "calibration" and self.calibration is None:
            raise ValueError("kind: calibration needs a calibration: section (board: ...)")
        if self.kind == "light_field" and self.calibration is not None:
            raise ValueError("a calibration: section needs kind: calibration")
        return self

    @field_validator("uv_samples")
    @classmethod
    def _uv(cls, v: tuple[int, int]) -> tuple[int, int]:
        if not (1 <= v[0] <= 1024 and 1 <= v[1] <= 1024):
            raise ValueError(f"uv samples must be 1..1024 each, got {list(v)}")
        return v

    @field_validator("st_samples")
    @classmethod
    def _st(cls, v: tuple[int, int]) -> tuple[int, int]:
        if not (2 <= v[0] <= 8192 and 2 <= v[1] <= 8192):
            raise ValueError(f"st samples must be 2..8192 each, got {list(v)}")
        return v

    @property
    def n_images(self) -> int:
        return len(self.turntable_deg) * self.uv_samples[0] * self.uv_samples[1]

    def to_yaml(self) -> str:
        return yaml.safe_dump(json.loads(self.model_dump_json()), sort_keys=False)

    @classmethod
    def from_yaml(cls, text: str, source: str = "<recipe>") -> Recipe:
        """A recipe from YAML text (errors: :class:`ConfigError` naming ``source``)."""
        return parse_yaml_model(text, cls, source, error=ConfigError)

    def digest(self) -> str:
        """sha256 of the canonical JSON form: the journal's recipe hash."""
        return hashlib.sha256(
            json.dumps(self.model_dump(mode="json"), sort_keys=True).encode()).hexdigest()

#: The recipe as ``sim render-slab --recipe`` reads it: the same schema as the daemon's.
RecipeConfig = Recipe


# -- loading -------------------------------------------------------------------------------
def load_rig(path: str | Path) -> RigFile:
    """The rig file at ``path``, every section checked (errors: ``RigFileError``)."""
    return load_rig_file(path)


def _here(base: Path, p: str | None) -> str | None:
    return p if p is None or Path(p).is_absolute() else str((base / p).resolve())


def load_scene(path: str | Path) -> SceneConfig:
    """The scene at ``path``; relative texture, mesh and board paths are made relative to
    the scene file."""
    scene = load_yaml_model(path, SceneConfig, error=ConfigError)
    base = Path(path).resolve().parent
    objects = []
    for obj in scene.objects:
        upd: dict[str, Any] = {}
        if obj.mesh_path is not None:
            upd["mesh_path"] = _here(base, obj.mesh_path)
        if obj.board_yaml is not None:
            upd["board_yaml"] = _here(base, obj.board_yaml)
        tex = obj.texture
        if tex is not None and tex.path:
            upd["texture"] = tex.model_copy(update={"path": _here(base, tex.path)})
        objects.append(obj.model_copy(update=upd) if upd else obj)
    return scene.model_copy(update={"objects": objects})


def resolve_recipe_paths(recipe: Recipe, base: Path) -> Recipe:
    """``recipe`` with its relative paths (``scene``, the calibration files) made relative
    to ``base`` (the recipe file's folder)."""
    if recipe.scene is not None:
        recipe = recipe.model_copy(update={"scene": _here(base, recipe.scene)})
    c = recipe.calibration
    if c is not None:
        recipe = recipe.model_copy(update={"calibration": c.model_copy(update={
            "board": _here(base, c.board), "lens": _here(base, c.lens),
            "lens_poses": _here(base, c.lens_poses),
            "gantry_poses": _here(base, c.gantry_poses)})})
    return recipe


def load_recipe(path: str | Path) -> Recipe:
    """The recipe at ``path`` (the daemon's schema: an unknown key anywhere is an error at
    its line); relative paths are made relative to the recipe file."""
    recipe = load_yaml_model(path, Recipe, error=ConfigError)
    return resolve_recipe_paths(recipe, Path(path).resolve().parent)

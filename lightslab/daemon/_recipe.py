"""Scan recipes (``configs/recipes/*.yaml``): small pydantic models with a YAML round trip
and a published JSON Schema (``lightslab recipe schema``).

The format extends the simulation's recipe (``sim render-slab --recipe`` reads the same
file and ignores what it does not know): ``uv_samples`` (NU, NV), ``st_samples`` (NS, NT),
``turntable_deg`` (one slab per orientation), ``slab`` (placement), plus what a scan needs:
``aim``, ``camera``, ``settle``, ``reprojection``, ``order``, ``output`` and, for simulated
rigs, ``scene``.

Units and frames: lengths in mm, angles in degrees, times in seconds. The uv rectangle
``slab.uv_x_mm`` x ``slab.uv_y_mm`` is carriage travel on the gantry plane, measured from
the home pose (joints x = y = 0); the st plane passes through the object centre, parallel
to the gantry plane; ``aim.target_mm`` is in the daemon's world frame (origin at the object
centre, z up the turntable axis, y from the gantry towards the object).

Errors (:class:`RecipeError`) name ``file:line:column`` and the field, unknown keys too.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from ._models import RecipeError

#: Filters of the keystone reprojection (``lightslab.calibration.FILTERS``).
ReprojectionFilter = Literal["nearest", "bilinear", "bicubic", "lanczos4", "area"]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class SlabSpec(_Strict):
    """Slab placement (mm). uv: carriage travel from home; st: through the object centre."""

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

    @field_validator("st_size_mm")
    @classmethod
    def _positive(cls, v: tuple[float, float]) -> tuple[float, float]:
        if not (v[0] > 0 and v[1] > 0):
            raise ValueError(f"st size must be positive, got {list(v)}")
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
        return parse_recipe(text, source)

    def digest(self) -> str:
        """sha256 of the canonical JSON form: the journal's recipe hash."""
        return hashlib.sha256(
            json.dumps(self.model_dump(mode="json"), sort_keys=True).encode()).hexdigest()


# -- loading with file:line:column --------------------------------------------------------
def _locate(node: yaml.Node | None, loc: tuple[int | str, ...],
            at_key: bool = False) -> tuple[int, int] | None:
    """1-based (line, column) of the YAML node at pydantic's error location (of its key
    when ``at_key``: an unknown key is pointed at, not its value)."""
    if node is None:
        return None
    mark = node.start_mark
    for key in loc:
        nxt: yaml.Node | None = None
        if isinstance(node, yaml.MappingNode):
            for k, v in node.value:
                if k.value == key:
                    mark, nxt = k.start_mark, v
                    break
        elif isinstance(node, yaml.SequenceNode) and isinstance(key, int) \
                and key < len(node.value):
            nxt = node.value[key]
            mark = nxt.start_mark
        if nxt is None:
            break
        node = nxt
        if not isinstance(node, yaml.MappingNode) and not (at_key and key == loc[-1]):
            mark = node.start_mark
    return mark.line + 1, mark.column + 1


def parse_recipe(text: str, source: str = "<recipe>",
                 base_dir: Path | None = None) -> Recipe:
    """A recipe from YAML text; ``source`` names it in errors; a relative ``scene`` is
    resolved against ``base_dir``."""
    try:
        node = yaml.compose(text, Loader=yaml.SafeLoader)
        data = yaml.safe_load(text)
    except yaml.MarkedYAMLError as exc:
        m = exc.problem_mark
        where = f"{source}:{m.line + 1}:{m.column + 1}" if m else source
        raise RecipeError(f"{where}: not valid YAML ({exc.problem})") from exc
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise RecipeError(f"{source}:1:1: a recipe is a mapping of keys, got {type(data).__name__}")
    recipe = validate_recipe(data, source, node)
    if base_dir is None:
        return recipe

    def here(p: str | None) -> str | None:
        return p if p is None or Path(p).is_absolute() else str((base_dir / p).resolve())

    if recipe.scene is not None:
        recipe = recipe.model_copy(update={"scene": here(recipe.scene)})
    c = recipe.calibration
    if c is not None:
        recipe = recipe.model_copy(update={"calibration": c.model_copy(update={
            "board": here(c.board), "lens": here(c.lens), "lens_poses": here(c.lens_poses),
            "gantry_poses": here(c.gantry_poses)})})
    return recipe


def validate_recipe(data: dict[str, Any], source: str = "<recipe>",
                    node: yaml.Node | None = None) -> Recipe:
    try:
        return Recipe.model_validate(data)
    except ValidationError as exc:
        lines = []
        for err in exc.errors():
            loc = tuple(err["loc"])
            pos = _locate(node, loc, err["type"] == "extra_forbidden")
            where = f"{source}:{pos[0]}:{pos[1]}" if pos else source
            field = ".".join(str(k) for k in loc) or "(top level)"
            msg = "unknown key" if err["type"] == "extra_forbidden" else err["msg"]
            lines.append(f"{where}: {field}: {msg}")
        raise RecipeError("; ".join(lines)) from exc


def load_recipe(path: str | Path) -> Recipe:
    """Read a recipe file; errors name ``file:line:column`` and the field."""
    p = Path(path)
    try:
        text = p.read_text()
    except FileNotFoundError as exc:
        raise RecipeError(f"{p}: no such recipe file") from exc
    except (IsADirectoryError, PermissionError, UnicodeDecodeError) as exc:
        raise RecipeError(f"{p}: cannot read the recipe ({exc})") from exc
    return parse_recipe(text, str(p), p.resolve().parent)


def recipe_schema() -> dict[str, Any]:
    """The recipe's JSON Schema."""
    schema = Recipe.model_json_schema()
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["title"] = "lightslab scan recipe"
    return schema

"""Scan recipes (``configs/recipes/*.yaml``): loading with errors the REST layer maps to
HTTP 422, and the published JSON Schema (``lightslab recipe schema``).

The schema is the simulation's (:class:`lightslab.simulation.Recipe`, whose docstring
states units and frames): ``sim render-slab --recipe`` and the daemon read the same file
with the same models, so a typo anywhere (``uv_sampels:``) is refused by both, at its line.

Errors (:class:`RecipeError`) name ``file:line:column`` and the field, unknown keys too,
all on one line.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from lightslab.lightfield import parse_yaml_model, validate_node
from lightslab.simulation import (
    AimSpec,
    CalibrationSpec,
    CameraSpec,
    Recipe,
    ReprojectionSpec,
    SettleSpec,
    SlabSpec,
    resolve_recipe_paths,
)

from ._models import RecipeError

__all__ = [
    "AimSpec",
    "CalibrationSpec",
    "CameraSpec",
    "Recipe",
    "ReprojectionSpec",
    "SettleSpec",
    "SlabSpec",
    "load_recipe",
    "parse_recipe",
    "recipe_schema",
    "validate_recipe",
]


def parse_recipe(text: str, source: str = "<recipe>",
                 base_dir: Path | None = None) -> Recipe:
    """A recipe from YAML text; ``source`` names it in errors; relative paths (``scene``,
    the calibration files) are resolved against ``base_dir``."""
    recipe = parse_yaml_model(text, Recipe, source, error=RecipeError)
    return recipe if base_dir is None else resolve_recipe_paths(recipe, base_dir)


def validate_recipe(data: dict[str, Any], source: str = "<recipe>") -> Recipe:
    """A recipe from already-parsed data (a JSON request body); errors name ``source``."""
    return validate_node(Recipe, data, None, source, error=RecipeError)


def load_recipe(path: str | Path) -> Recipe:
    """Read a recipe file; errors name ``file:line:column`` and the field."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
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

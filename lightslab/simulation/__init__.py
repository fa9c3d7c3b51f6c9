"""Simulation layer: a MuJoCo gantry, turntable, object and lights; scene-driven effects;
ground-truth light slabs and views.

Units: YAML in mm/degrees; :class:`SimRig` joints in SI (m, rad); light-field geometry
(slabs, ``PinholeCamera`` translations) in mm. See ``_rig`` for the world API.
"""

import os as _os

# Offscreen rendering needs EGL, chosen when mujoco is first imported.
_os.environ.setdefault("MUJOCO_GL", "egl")
_os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

from ._config import (
    CameraIntrinsics,
    ConfigError,
    EffectConfig,
    GantryConfig,
    LightConfig,
    ObjectConfig,
    RecipeConfig,
    RigConfig,
    SceneConfig,
    SlabPlacement,
    TextureConfig,
    load_recipe,
    load_rig,
    load_scene,
)
from ._effects import EFFECTS, Effect, EffectStack, ViewSpec
from ._groundtruth import (
    recipe_slab_args,
    render_ground_truth_view,
    render_ideal_slab,
    render_slab_image,
    sheared_camera,
    slab_for_rig,
)
from ._mjcf import JOINT_NAMES, MJCF, build_mjcf
from ._rig import DEFAULT_RIG, SimRig, camera_from_view, principal_pixel, view_from_camera
from ._textures import make_texture

__all__ = [
    "DEFAULT_RIG",
    "EFFECTS",
    "JOINT_NAMES",
    "MJCF",
    "CameraIntrinsics",
    "ConfigError",
    "Effect",
    "EffectConfig",
    "EffectStack",
    "GantryConfig",
    "LightConfig",
    "ObjectConfig",
    "RecipeConfig",
    "RigConfig",
    "SceneConfig",
    "SimRig",
    "SlabPlacement",
    "TextureConfig",
    "ViewSpec",
    "build_mjcf",
    "camera_from_view",
    "load_recipe",
    "load_rig",
    "load_scene",
    "make_texture",
    "principal_pixel",
    "recipe_slab_args",
    "render_ground_truth_view",
    "render_ideal_slab",
    "render_slab_image",
    "sheared_camera",
    "slab_for_rig",
    "view_from_camera",
]

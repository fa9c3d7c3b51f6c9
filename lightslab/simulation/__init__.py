"""Simulation layer: a MuJoCo gantry, turntable, object and lights; scene-driven effects;
ground-truth light slabs and views.

Units: YAML in mm/degrees; :class:`SimRig` joints in mm (x, y) and rad, MuJoCo's metres
kept inside; light-field geometry
(slabs, ``PinholeCamera`` translations) in mm. See ``_rig`` for the world API.

Modules stack without cycles: ``_errors`` < ``_effects`` (views, images, the MuJoCo model)
< ``_config`` (scene and recipe models; the rig file's schema is the core's) <
``_textures`` < ``_mjcf`` < ``_rig`` < ``_groundtruth``.
"""

import os as _os

# Offscreen rendering needs EGL, chosen when mujoco is first imported.
_os.environ.setdefault("MUJOCO_GL", "egl")
_os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

from ._config import (
    AimSpec,
    CalibrationSpec,
    CameraIntrinsics,
    CameraSpec,
    ConfigError,
    EffectConfig,
    GantryConfig,
    JointSpeeds,
    LightConfig,
    ObjectConfig,
    Recipe,
    RecipeConfig,
    ReprojectionSpec,
    RigConfig,
    SceneConfig,
    SettleSpec,
    SlabPlacement,
    SlabSpec,
    TextureConfig,
    load_recipe,
    load_rig,
    load_scene,
    resolve_recipe_paths,
)
from ._depthtruth import (
    close_depth_renderers,
    render_depth_view,
    true_depths,
    true_slab_depth,
    true_slab_points,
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
    "AimSpec",
    "CalibrationSpec",
    "CameraIntrinsics",
    "CameraSpec",
    "ConfigError",
    "Effect",
    "EffectConfig",
    "EffectStack",
    "GantryConfig",
    "JointSpeeds",
    "LightConfig",
    "ObjectConfig",
    "Recipe",
    "RecipeConfig",
    "ReprojectionSpec",
    "RigConfig",
    "SceneConfig",
    "SettleSpec",
    "SimRig",
    "SlabPlacement",
    "SlabSpec",
    "TextureConfig",
    "ViewSpec",
    "build_mjcf",
    "camera_from_view",
    "close_depth_renderers",
    "load_recipe",
    "load_rig",
    "load_scene",
    "make_texture",
    "principal_pixel",
    "recipe_slab_args",
    "render_depth_view",
    "render_ground_truth_view",
    "render_ideal_slab",
    "render_slab_image",
    "resolve_recipe_paths",
    "sheared_camera",
    "slab_for_rig",
    "true_depths",
    "true_slab_depth",
    "true_slab_points",
    "view_from_camera",
]

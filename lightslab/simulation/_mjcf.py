"""MJCF generation from a rig file and a scene file.

Model layout (MuJoCo works in SI: metres, radians, kg)
------------------------------------------------------
* ``world`` (z up). Body ``turntable`` at the origin with hinge joint ``turntable`` about
  +z; it carries the scene's objects and the light hub's lights (paper fig. 10, so the
  lighting stays fixed relative to the object).
* Gantry chain: ``carriage_x`` at ``(0, -standoff, 0)`` with slide joint ``x`` (+x) ->
  ``carriage_y`` with slide joint ``y`` (+z, up) -> ``pan_head`` with hinge ``pan`` (+z,
  optionally tilted) -> ``tilt_head`` with hinge ``tilt`` (+x, optionally tilted) -> the
  camera ``rig_cam`` at the centre of projection (``cop_offset_mm`` from the axes'
  intersection). Positive pan turns the view towards -x, positive tilt turns it up.
* Every joint has limits and a position actuator of the same name (``ctrlrange`` = the
  joint range). Gains are placeholders; only the ``servo_dynamics`` effect uses them.
* The headlight is always active (with the scene's ``ambient`` and ``headlight``
  intensities, possibly 0): an inactive one leaves OpenGL's default ambient of 0.3 on.
* ``view_cam``: a free camera in the world whose pose and intrinsics are set at render
  time, for ground-truth renders of any :class:`~lightslab.lightfield.PinholeCamera`.
* MuJoCo cameras look along their -z with +y up; OpenCV's along +z with +y down. The rig
  camera's frame is generated so that its OpenCV frame at pan = tilt = 0 is x = world +x,
  y = world -z, z = world +y (``R_mj = R_cv @ diag(1, -1, -1)``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from xml.sax.saxutils import quoteattr

import numpy as np

from ._config import ConfigError, ObjectConfig, RigConfig, SceneConfig
from ._textures import make_texture, mesh_bytes, png_bytes

MM = 1e-3
DEG = np.pi / 180.0
JOINT_NAMES: tuple[str, ...] = ("x", "y", "pan", "tilt", "turntable")
#: OpenCV camera axes expressed in MuJoCo camera axes (and back): diag(1, -1, -1).
CV_FROM_MJ = np.diag([1.0, -1.0, -1.0])


def rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]], dtype=np.float64)


def rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=np.float64)


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=np.float64)


def euler_xyz(deg: tuple[float, float, float] | np.ndarray) -> np.ndarray:
    """Rotation for MuJoCo's default ``euler`` (intrinsic x, then y, then z), degrees."""
    a, b, c = (float(v) * DEG for v in deg)
    return rot_x(a) @ rot_y(b) @ rot_z(c)


def mat_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation matrix."""
    import mujoco

    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=np.float64).reshape(9))
    return q


#: Rig camera's OpenCV frame at pan = tilt = 0, in the world: columns x, y, z.
R_WORLD_CV_HOME = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]]).T


def _f(v: object) -> str:
    arr = np.atleast_1d(np.asarray(v, dtype=np.float64))
    return " ".join(f"{x:.10g}" for x in arr)


@dataclass
class MJCF:
    """An MJCF document plus its in-memory assets (textures as PNG, meshes)."""

    xml: str
    assets: dict[str, bytes] = field(default_factory=dict)


def board_spec(obj: ObjectConfig) -> Any:
    """The ``BoardSpec`` of a ``board`` object (default board when none is given)."""
    from lightslab.calibration import BoardSpec, load_board

    if obj.board_yaml is not None:
        return load_board(obj.board_yaml)
    kw = dict(obj.board or {})
    if "squares" in kw:
        kw["squares"] = tuple(kw["squares"])
    try:
        return BoardSpec(**kw)
    except TypeError as exc:
        raise ConfigError(f"object {obj.name or 'board'}: bad board keywords ({exc})") from exc


def board_size_mm(spec: Any) -> tuple[float, float]:
    """Printed board size including margins (mm): the raster's size over px_per_mm."""
    w, h = spec.image_size_px
    return (w / spec.px_per_mm, h / spec.px_per_mm)


def _object_xml(k: int, obj: ObjectConfig, assets: dict[str, bytes], asset_xml: list[str]
                ) -> str:
    name = obj.name or f"object{k}"
    mat = f"mat_{k}"
    tex_name = f"tex_{k}"
    fname = f"{tex_name}.png"
    look = f'emission="{obj.emission:g}" specular="{obj.specular:g}" shininess="0.3"'
    if obj.kind == "board":
        spec = board_spec(obj)
        grey = spec.render_png(with_text=False)
        assets[fname] = png_bytes(np.repeat(grey[..., None], 3, axis=-1))
        asset_xml.append(f'<texture name="{tex_name}" type="2d" file="{fname}"/>')
        asset_xml.append(f'<material name="{mat}" texture="{tex_name}" rgba="1 1 1 1" {look}/>')
        obj = obj.model_copy(update={"size_mm": board_size_mm(spec)})
    elif obj.texture is not None:
        assets[fname] = png_bytes(make_texture(obj.texture))
        # Boxes take a cube texture (each face shows the image); the rest a 2d map.
        ttype = "cube" if obj.kind == "box" else "2d"
        asset_xml.append(f'<texture name="{tex_name}" type="{ttype}" file="{fname}"/>')
        asset_xml.append(f'<material name="{mat}" texture="{tex_name}" '
                         f'texrepeat="{_f(obj.texrepeat)}" rgba="1 1 1 1" {look}/>')
    else:
        asset_xml.append(f'<material name="{mat}" rgba="{_f(obj.rgba)}" {look}/>')
    pos = _f(np.asarray(obj.pos_mm) * MM)
    euler = _f(np.asarray(obj.euler_deg) * DEG)
    size = np.asarray(obj.size_mm, dtype=np.float64) * MM
    need = {"box": 3, "sphere": 1, "cylinder": 2, "capsule": 2, "ellipsoid": 3, "card": 2,
            "board": 2, "mesh": 0}[obj.kind]
    if need and len(size) < need:
        raise ConfigError(f"object {name!r}: kind {obj.kind} needs {need} size_mm values")
    orient = f'zaxis="{_f(obj.zaxis)}"' if obj.zaxis is not None else f'euler="{euler}"'
    common = f'name={quoteattr(name)} material="{mat}" pos="{pos}" {orient}'
    if obj.kind in ("card", "board"):
        # Flat rectangle in the x-z plane facing -y; texture upright (v up the card).
        w, h = size[0] / 2, size[1] / 2
        mesh = f"mesh_{k}"
        # MuJoCo lights per vertex, so the face is a grid of about 10 mm cells (capped)
        # to keep spotlights right on big cards; a back face 0.1 mm behind gives the
        # mesh a volume (a flat mesh has no convex hull).
        n = int(np.clip(np.ceil(max(2 * w, 2 * h) / 0.01), 1, 48))
        a = np.linspace(0.0, 1.0, n + 1)
        ga, gb = np.meshgrid(a, a)  # ga along width, gb up the card
        front = np.stack([(ga * 2 - 1) * w, np.zeros_like(ga), (gb * 2 - 1) * h], -1).reshape(-1, 3)
        # MuJoCo mesh texcoords: v = 0 is the image's top row, so v = 1 - up.
        uv_front = np.stack([ga, 1.0 - gb], -1).reshape(-1, 2)
        d = 1e-4
        back = np.array([[-w, d, -h], [w, d, -h], [w, d, h], [-w, d, h]])
        uv_back = np.array([[0, 1], [1, 1], [1, 0], [0, 0.0]])
        idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
        v00, v01, v11, v10 = idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]
        tris = [np.stack([v00, v01, v11], -1).reshape(-1, 3),
                np.stack([v00, v11, v10], -1).reshape(-1, 3)]
        b = (n + 1) ** 2
        c0, c1, c2, c3 = idx[0, 0], idx[0, n], idx[n, n], idx[n, 0]
        tris.append(np.array([[b, b + 2, b + 1], [b, b + 3, b + 2],
                              [c0, b, b + 1], [c0, b + 1, c1], [c1, b + 1, b + 2],
                              [c1, b + 2, c2], [c2, b + 2, b + 3], [c2, b + 3, c3],
                              [c3, b + 3, b], [c3, b, c0]]))
        verts = np.vstack([front, back])
        uvs = np.vstack([uv_front, uv_back])
        faces = np.vstack(tris).astype(int)
        asset_xml.append(
            f'<mesh name="{mesh}" vertex="{_f(verts.ravel())}" texcoord="{_f(uvs.ravel())}" '
            f'face="{" ".join(map(str, faces.ravel()))}"/>'
        )
        return f'<geom type="mesh" mesh="{mesh}" {common}/>'
    if obj.kind == "mesh":
        if not obj.mesh_path:
            raise ConfigError(f"object {name!r}: kind mesh needs mesh_path")
        fname = f"mesh_{k}{Path(obj.mesh_path).suffix.lower()}"
        assets[fname] = mesh_bytes(obj.mesh_path)
        s = obj.mesh_scale * MM
        asset_xml.append(f'<mesh name="mesh_{k}" file="{fname}" scale="{s:g} {s:g} {s:g}"/>')
        return f'<geom type="mesh" mesh="mesh_{k}" {common}/>'
    sz = size[:need]
    return f'<geom type="{obj.kind}" size="{_f(sz)}" {common}/>'


def _light_xml(k: int, light: object) -> list[str]:
    from ._config import LightConfig

    assert isinstance(light, LightConfig)
    pos = np.asarray(light.pos_mm) * MM
    direction = np.asarray(light.target_mm) * MM - pos
    norm = np.linalg.norm(direction)
    direction = direction / norm if norm > 0 else np.array([0.0, 0.0, -1.0])
    return [
        f'<light name="light{k}" pos="{_f(pos)}" dir="{_f(direction)}" '
        f'diffuse="{_f([light.diffuse] * 3)}" specular="{_f([light.specular] * 3)}" '
        f'castshadow="{"true" if light.castshadow else "false"}" directional="false" '
        f'attenuation="1 0 0" cutoff="60" exponent="1"/>'
    ]


def _diffused(lights: list, enabled: bool) -> list:
    """With a diffuser, each spot becomes a 3x3 grid of dimmer, shadowless lights."""
    if not enabled:
        return list(lights)
    out = []
    for light in lights:
        for dx in (-150.0, 0.0, 150.0):
            for dz in (-150.0, 0.0, 150.0):
                p = np.asarray(light.pos_mm) + np.array([dx, 0.0, dz])
                out.append(light.model_copy(update={
                    "pos_mm": tuple(p), "diffuse": light.diffuse / 9.0,
                    "specular": light.specular / 9.0, "castshadow": False}))
    return out


def build_mjcf(rig: RigConfig, scene: SceneConfig, max_frame_px: int = 2048) -> MJCF:
    """MJCF for ``rig`` + ``scene``. ``max_frame_px`` sizes the offscreen buffer (frames
    larger than MuJoCo's default 640 need ``<visual><global offwidth offheight>``)."""
    g = rig.gantry
    cam = rig.camera
    assets: dict[str, bytes] = {}
    asset_xml: list[str] = []
    frame = max(max_frame_px, cam.width, cam.height)

    turn_children: list[str] = []
    world_children: list[str] = []
    for k, obj in enumerate(scene.objects):
        xml = _object_xml(k, obj, assets, asset_xml)
        (turn_children if obj.on_turntable else world_children).append(xml)
    for k, light in enumerate(_diffused(scene.lights, scene.diffuser)):
        xml_lines = _light_xml(k, light)
        (turn_children if light.on_turntable else world_children).extend(xml_lines)
    if scene.platter_z_mm is not None:
        asset_xml.append('<material name="platter" rgba="0.25 0.25 0.25 1" specular="0"/>')
        turn_children.append(
            f'<geom name="platter" type="cylinder" size="0.15 0.01" '
            f'pos="0 0 {scene.platter_z_mm * MM - 0.01:.6g}" material="platter"/>'
        )
    if scene.surround:
        # Black velvet: a box around the set, far behind the object and below it.
        asset_xml.append('<material name="velvet" rgba="0 0 0 1" specular="0" shininess="0"/>')
        world_children.append(
            '<geom name="velvet_back" type="box" size="3 0.01 3" pos="0 1.5 0" '
            'material="velvet"/>'
        )

    # Joint axes (optionally tipped, to model a misaligned head).
    pan_axis = (rot_y(g.pan_axis_tilt_deg[1] * DEG) @ rot_x(g.pan_axis_tilt_deg[0] * DEG)
                @ [0, 0, 1.0])
    tilt_axis = (rot_z(g.tilt_axis_tilt_deg[1] * DEG) @ rot_y(g.tilt_axis_tilt_deg[0] * DEG)
                 @ [1.0, 0, 0])
    R_world_cv = euler_xyz(g.camera_rotation_deg) @ R_WORLD_CV_HOME
    R_world_mj = R_world_cv @ CV_FROM_MJ
    cam_quat = mat_to_quat(R_world_mj)
    cop = np.asarray(g.cop_offset_mm) * MM
    px = (cam.width - 1) / 2.0 - cam.cx_px
    py = (cam.height - 1) / 2.0 - cam.cy_px
    mc, mh = g.carriage_mass_kg, g.head_mass_kg

    def rng(lo_hi: tuple[float, float], scale: float) -> str:
        return _f(np.asarray(lo_hi) * scale)

    ranges = {
        "x": rng(g.x_travel_mm, MM), "y": rng(g.y_travel_mm, MM),
        "pan": rng(g.pan_range_deg, DEG), "tilt": rng(g.tilt_range_deg, DEG),
        "turntable": rng(g.turntable_range_deg, DEG),
    }
    actuators = "\n    ".join(
        f'<position name="{j}" joint="{j}" kp="100" ctrlrange="{ranges[j]}" ctrllimited="true"/>'
        for j in JOINT_NAMES
    )
    bg = _f(scene.background_rgb)
    xml = f"""<mujoco model={quoteattr(scene.name)}>
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" integrator="implicitfast"/>
  <statistic extent="1" center="0 0 0"/>
  <default><geom contype="0" conaffinity="0"/></default>
  <visual>
    <global offwidth="{frame}" offheight="{frame}"/>
    <quality shadowsize="2048" offsamples="4"/>
    <map znear="0.005" zfar="20"/>
    <headlight active="1" ambient="{_f([scene.ambient] * 3)}"
      diffuse="{_f([scene.headlight] * 3)}" specular="0 0 0"/>
    <rgba fog="{bg} 1" haze="{bg} 1"/>
  </visual>
  <asset>
    <texture name="sky" type="skybox" builtin="flat" rgb1="{bg}" rgb2="{bg}" width="8" height="8"/>
    {chr(10).join("    " + a for a in asset_xml)}
  </asset>
  <worldbody>
    {chr(10).join("    " + c for c in world_children)}
    <camera name="view_cam" pos="0 -1 0" xyaxes="1 0 0 0 0 1"/>
    <body name="turntable" pos="0 0 0">
      <inertial pos="0 0 0" mass="1" diaginertia="0.01 0.01 0.01"/>
      <joint name="turntable" type="hinge" axis="0 0 1" range="{ranges["turntable"]}" damping="1"/>
      {chr(10).join("      " + c for c in turn_children)}
    </body>
    <body name="carriage_x" pos="0 {-g.standoff_mm * MM:.10g} 0" gravcomp="1">
      <inertial pos="0 0 0" mass="{mc:g}" diaginertia="0.01 0.01 0.01"/>
      <joint name="x" type="slide" axis="1 0 0" range="{ranges["x"]}" damping="10"/>
      <body name="carriage_y" gravcomp="1">
        <inertial pos="0 0 0" mass="{mc / 2:g}" diaginertia="0.005 0.005 0.005"/>
        <joint name="y" type="slide" axis="0 0 1" range="{ranges["y"]}" damping="10"/>
        <body name="pan_head" gravcomp="1">
          <inertial pos="0 0 0" mass="{mh:g}" diaginertia="0.001 0.001 0.001"/>
          <joint name="pan" type="hinge" axis="{_f(pan_axis)}" range="{ranges["pan"]}"
            damping="0.1"/>
          <body name="tilt_head" gravcomp="1">
            <inertial pos="0 0 0" mass="{mh / 2:g}" diaginertia="0.0005 0.0005 0.0005"/>
            <joint name="tilt" type="hinge" axis="{_f(tilt_axis)}" range="{ranges["tilt"]}"
              damping="0.1"/>
            <camera name="rig_cam" pos="{_f(cop)}" quat="{_f(cam_quat)}"
              focalpixel="{_f([cam.fx, cam.fy])}" principalpixel="{_f([px, py])}"
              resolution="{cam.width} {cam.height}" sensorsize="{cam.width} {cam.height}"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    {actuators}
  </actuator>
</mujoco>
"""
    return MJCF(xml=xml, assets=assets)

"""Scene-driven effects: each a separate stage; an effect the scene does not list costs
nothing (it is never instantiated, so none of its code runs).

A frame is made as follows (:meth:`SimRig.render`):

1. **time samples** (``motion_blur``): instants over the exposure, the rig advancing
   (kinematically, or by ``mj_step`` when ``servo_dynamics`` is listed) between them;
2. **aperture samples** (``depth_of_field``): pinhole views over the lens aperture, each a
   sheared view that keeps the focal plane fixed (paper section 3.1, figure 8);
3. **light scale** (``flicker``): the hub lights' intensity at each instant;
4. **render view** (``lens_distortion``): an oversized pinhole render to inverse-map from;
5. the samples are averaged in linear DN (0..255 float), then **process** stages run in a
   fixed order: ``lens_distortion`` (remap), ``vignetting``, ``exposure_gain``, ``noise``;
6. rounding to uint8.

Joint-side stages: ``servo_dynamics`` (``setup``: actuator gains, dynamics on) and
``backlash`` (``filter_output``: a dead band between motor and axis; joint positions in mm
for x/y, rad for the others, as ``SimRig``'s public joints).

The rendered uint8 values are treated as linear (no gamma). Each stage's parameters are a
pydantic model: unknown keys are an error naming the scene file and line.

Effects depend only on what they act on (views, images, the MuJoCo model in ``setup``),
never on the rig, so this module sits below the scene models and the rig.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any, ClassVar, Literal

import cv2
import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from lightslab.lightfield import F32, F64, FieldError

from ._errors import ConfigError

if TYPE_CHECKING:
    import mujoco


@dataclass(frozen=True)
class ViewSpec:
    """A pinhole view in **metres**, OpenCV camera frame (x right, y down, z forward),
    pixel (0, 0) at the centre of the top-left pixel. ``R_world_cv`` columns are the camera
    axes in the world; ``C_world_m`` the centre of projection."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    R_world_cv: F64
    C_world_m: F64

    def key(self) -> tuple[float, ...]:
        return (self.fx, self.fy, self.cx, self.cy, float(self.width), float(self.height))


class Effect(BaseModel):
    """Base of every stage. Subclasses override only the hooks they need; the pipeline
    calls a hook only on effects that override it."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    name: str
    effect_name: ClassVar[str] = ""
    #: Position among the process stages (lower first).
    order: ClassVar[int] = 100
    uses_dynamics: ClassVar[bool] = False

    def setup(self, model: mujoco.MjModel) -> None:
        """Once, when the rig's MuJoCo model is built."""

    def time_samples(self) -> list[tuple[float, float]]:
        """``(dt_s, weight)`` instants over the exposure, relative to its start."""
        return [(0.0, 1.0)]

    def frame_duration_s(self) -> float:
        """How long a frame takes (the rig's clock advances by this much)."""
        return 0.0

    def aperture_samples(self, views: list[tuple[ViewSpec, float]]) -> list[tuple[ViewSpec, float]]:
        return views

    def light_scale(self, t_s: float, rng: np.random.Generator) -> float:
        return 1.0

    def render_view(self, view: ViewSpec, max_px: int) -> ViewSpec:
        return view

    def process(self, img: F32, view: ViewSpec, rng: np.random.Generator) -> F32:
        return img

    def filter_output(self, joint: str, motor: float, previous: float) -> float:
        """The axis position for motor position ``motor`` (was ``previous``), both in the
        joint's unit (mm for x/y, rad for pan/tilt/turntable)."""
        return motor


EFFECTS: dict[str, type[Effect]] = {}
HOOKS: tuple[str, ...] = ("setup", "time_samples", "frame_duration_s", "aperture_samples",
                          "light_scale", "render_view", "process", "filter_output")


def _register[E: type[Effect]](cls: E) -> E:
    EFFECTS[cls.effect_name] = cls
    return cls


def overrides(effect: Effect, hook: str) -> bool:
    return getattr(type(effect), hook) is not getattr(Effect, hook)


# -- optics ---------------------------------------------------------------------------------
@_register
class LensDistortion(Effect):
    """Lens distortion by inverse mapping from an oversized pinhole render.

    ``model: opencv8`` with ``coeffs = [k1, k2, p1, p2, k3, k4, k5, k6]`` (OpenCV's
    rational model on normalised coordinates), or any mrcal lens model name
    (``LENSMODEL_...``) with its distortion parameters in ``coeffs``; the camera's fx, fy,
    cx, cy are the model's. For each output pixel ``mrcal.unproject`` gives its ray and the
    pinhole render (``supersample`` times finer, big enough for every ray) is sampled there
    bilinearly; with ``supersample = k > 1`` each output pixel averages k x k such samples
    over its area (a box filter), which removes most of the resampling error.
    """

    effect_name: ClassVar[str] = "lens_distortion"
    order: ClassVar[int] = 10
    model: str = "opencv8"
    coeffs: list[float] = Field(default_factory=lambda: [-0.1, 0.02, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    margin_px: int = Field(default=2, ge=0)
    supersample: int = Field(default=1, ge=1, le=4)

    @field_validator("model")
    @classmethod
    def _known(cls, v: str) -> str:
        import mrcal

        name = "LENSMODEL_OPENCV8" if v == "opencv8" else v
        try:
            mrcal.lensmodel_num_params(name)
        except Exception as exc:
            raise ValueError(
                f"unknown lens model {v!r} (opencv8 or an mrcal LENSMODEL_...)"
            ) from exc
        return v

    @model_validator(mode="after")
    def _coeff_count(self) -> LensDistortion:
        import mrcal

        n = mrcal.lensmodel_num_params(self.lensmodel) - 4
        if len(self.coeffs) != n:
            raise FieldError((("coeffs",), f"{self.lensmodel} needs {n} coeffs, got "
                              f"{len(self.coeffs)}"))
        return self

    @property
    def lensmodel(self) -> str:
        return "LENSMODEL_OPENCV8" if self.model == "opencv8" else self.model

    def intrinsics(self, view: ViewSpec) -> F64:
        import mrcal

        n = mrcal.lensmodel_num_params(self.lensmodel) - 4
        if len(self.coeffs) != n:
            raise ConfigError(f"lens_distortion: {self.lensmodel} needs {n} coeffs, got "
                              f"{len(self.coeffs)}")
        return np.array([view.fx, view.fy, view.cx, view.cy, *self.coeffs], dtype=np.float64)

    def _normalised(self, view: ViewSpec) -> F64:
        """(k*k, H, W, 2) undistorted normalised coordinates of the rays through each
        output pixel's k x k sub-pixel sample points (k = ``supersample``)."""
        key = (self.lensmodel, self.supersample, *self.coeffs, *view.key())
        cached = _NORM_CACHE.get(key)
        if cached is not None:
            return cached
        import mrcal

        k = self.supersample
        sub = (np.arange(k) + 0.5) / k - 0.5
        ys, xs = np.mgrid[0:view.height, 0:view.width].astype(np.float64)
        q = np.stack([np.stack([xs + dx, ys + dy], axis=-1) for dy in sub for dx in sub])
        v = np.asarray(mrcal.unproject(q, self.lensmodel, self.intrinsics(view)),
                       dtype=np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = v[..., :2] / v[..., 2:3]
        if not np.isfinite(xy).all() or (v[..., 2] <= 0).any():
            raise ConfigError("lens_distortion: some pixels' rays do not point forwards")
        _NORM_CACHE[key] = xy
        return xy

    def _margins(self, view: ViewSpec) -> tuple[int, int, int, int]:
        """Output-pixel margins (left, right, top, bottom) the pinhole canvas needs."""
        xy = self._normalised(view)
        px = view.fx * xy[..., 0] + view.cx
        py = view.fy * xy[..., 1] + view.cy
        m = self.margin_px
        left = max(0, math.ceil(-px.min())) + m
        right = max(0, math.ceil(px.max() - (view.width - 1))) + m
        top = max(0, math.ceil(-py.min())) + m
        bottom = max(0, math.ceil(py.max() - (view.height - 1))) + m
        return left, right, top, bottom

    def render_view(self, view: ViewSpec, max_px: int) -> ViewSpec:
        left, right, top, bottom = self._margins(view)
        k = self.supersample
        W, H = k * (view.width + left + right), k * (view.height + top + bottom)
        if max(W, H) > max_px:
            raise ConfigError(f"lens_distortion: the oversized render ({W}x{H}) exceeds the "
                              f"offscreen buffer ({max_px}); build SimRig(max_frame_px=...) "
                              "larger or reduce the distortion/supersampling")
        # Pixel centres: canvas pixel c covers output coordinate (c + 0.5) / k - 0.5 - left.
        return replace(view, fx=k * view.fx, fy=k * view.fy,
                       cx=k * (view.cx + left + 0.5) - 0.5, cy=k * (view.cy + top + 0.5) - 0.5,
                       width=W, height=H)

    def process(self, img: F32, view: ViewSpec, rng: np.random.Generator) -> F32:
        # ``view`` is the output view; img is the oversized render for it.
        left, _, top, _ = self._margins(view)
        k = self.supersample
        out = np.zeros((view.height, view.width, img.shape[2]), dtype=np.float32)
        for xy in self._normalised(view):
            map_x = (k * (view.fx * xy[..., 0] + view.cx + left + 0.5) - 0.5).astype(np.float32)
            map_y = (k * (view.fy * xy[..., 1] + view.cy + top + 0.5) - 0.5).astype(np.float32)
            out += cv2.remap(img, map_x, map_y, interpolation=cv2.INTER_LINEAR,
                             borderMode=cv2.BORDER_REPLICATE)
        return out / np.float32(k * k)


_NORM_CACHE: dict[tuple[Any, ...], F64] = {}


@_register
class Vignetting(Effect):
    """``V = cos^4(theta)`` (if ``cos4``) ``* (1 + k1 r^2 + k2 r^4 + k3 r^6)``, with theta
    the pixel ray's angle off the optical axis and ``r`` the distance from the principal
    point over the half-diagonal of the image."""

    effect_name: ClassVar[str] = "vignetting"
    order: ClassVar[int] = 20
    cos4: bool = True
    k: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def factor(self, view: ViewSpec) -> F32:
        ys, xs = np.mgrid[0:view.height, 0:view.width].astype(np.float64)
        dx = (xs - view.cx) / view.fx
        dy = (ys - view.cy) / view.fy
        V = np.ones_like(dx)
        if self.cos4:
            V = 1.0 / (1.0 + dx * dx + dy * dy) ** 2
        r2 = ((xs - view.cx) ** 2 + (ys - view.cy) ** 2) / (
            0.25 * (view.width**2 + view.height**2))
        V = V * (1.0 + self.k[0] * r2 + self.k[1] * r2**2 + self.k[2] * r2**3)
        return V.astype(np.float32)

    def process(self, img: F32, view: ViewSpec, rng: np.random.Generator) -> F32:
        return img * self.factor(view)[..., None]


@_register
class ExposureGain(Effect):
    """Signal scales with ``exposure_s / reference_exposure_s`` and ``10^(gain_db/20)``;
    the sensor saturates at 255 DN. The scene's lighting is calibrated at the reference."""

    effect_name: ClassVar[str] = "exposure_gain"
    order: ClassVar[int] = 30
    exposure_s: float = Field(default=0.01, gt=0)
    reference_exposure_s: float = Field(default=0.01, gt=0)
    gain_db: float = 0.0

    @property
    def scale(self) -> float:
        return self.exposure_s / self.reference_exposure_s * 10.0 ** (self.gain_db / 20.0)

    def process(self, img: F32, view: ViewSpec, rng: np.random.Generator) -> F32:
        return np.minimum(img * np.float32(self.scale), np.float32(255.0))


@_register
class Noise(Effect):
    """Shot and read noise, in DN: a signal of ``S`` DN holds ``S * full_well_e / 255``
    electrons (Poisson), plus Gaussian read noise of ``read_sigma_dn``. Variance:
    ``S * 255 / full_well_e + read_sigma_dn^2`` (before rounding, which adds 1/12)."""

    effect_name: ClassVar[str] = "noise"
    order: ClassVar[int] = 40
    full_well_e: float = Field(default=10000.0, gt=0)
    read_sigma_dn: float = Field(default=1.0, ge=0)
    shot: bool = True

    def process(self, img: F32, view: ViewSpec, rng: np.random.Generator) -> F32:
        out = img
        if self.shot:
            e_per_dn = self.full_well_e / 255.0
            electrons = rng.poisson(np.maximum(img, 0.0).astype(np.float64) * e_per_dn)
            out = (electrons / e_per_dn).astype(np.float32)
        if self.read_sigma_dn > 0:
            out = out + rng.normal(0.0, self.read_sigma_dn, size=img.shape).astype(np.float32)
        return out


@_register
class DepthOfField(Effect):
    """Finite aperture: the frame averages ``samples`` pinhole views whose centres of
    projection cover an aperture of ``aperture_mm`` (diameter of a ``disk``, or side of a
    ``square`` as in the paper's prefilter, fig. 8) in the lens plane, each sheared so that
    the plane at ``focus_mm`` (along the optical axis) stays fixed. A point at depth Z is
    blurred over a circle of confusion of ``aperture * fx * |1/focus - 1/Z|`` pixels."""

    effect_name: ClassVar[str] = "depth_of_field"
    aperture_mm: float = Field(default=10.0, gt=0)
    focus_mm: float = Field(default=500.0, gt=0)
    samples: int = Field(default=32, ge=1)
    shape: Literal["disk", "square"] = "disk"

    def offsets_m(self) -> F64:
        """(N, 2) aperture sample offsets (x right, y down) in metres; equal weights."""
        n = self.samples
        a = self.aperture_mm * 1e-3
        if self.shape == "square":
            k = max(1, round(math.sqrt(n)))
            g = ((np.arange(k) + 0.5) / k - 0.5) * a
            gx, gy = np.meshgrid(g, g)
            return np.stack([gx.ravel(), gy.ravel()], axis=-1)
        # Vogel spiral: evenly spread samples over the disk.
        i = np.arange(n) + 0.5
        r = np.sqrt(i / n) * a / 2
        phi = i * math.pi * (3 - math.sqrt(5))
        return np.stack([r * np.cos(phi), r * np.sin(phi)], axis=-1)

    def aperture_samples(self, views: list[tuple[ViewSpec, float]]) -> list[tuple[ViewSpec, float]]:
        out = []
        F = self.focus_mm * 1e-3
        offsets = self.offsets_m()
        w = 1.0 / len(offsets)
        for view, weight in views:
            for dx, dy in offsets:
                C = view.C_world_m + view.R_world_cv @ np.array([dx, dy, 0.0])
                out.append((replace(view, C_world_m=C, cx=view.cx + view.fx * dx / F,
                                    cy=view.cy + view.fy * dy / F), weight * w))
        return out


# -- motion ---------------------------------------------------------------------------------
@_register
class MotionBlur(Effect):
    """The exposure lasts ``exposure_s``; the frame averages ``samples`` renders at evenly
    spaced instants over it while the rig keeps moving (its clock advances by the
    exposure). A point moving at v px/s streaks over ``v * exposure_s`` pixels."""

    effect_name: ClassVar[str] = "motion_blur"
    exposure_s: float = Field(default=0.02, gt=0)
    samples: int = Field(default=8, ge=1)

    def time_samples(self) -> list[tuple[float, float]]:
        n = self.samples
        return [((k + 0.5) / n * self.exposure_s, 1.0 / n) for k in range(n)]

    def frame_duration_s(self) -> float:
        return self.exposure_s


@_register
class ServoDynamics(Effect):
    """Position servos with finite stiffness: ``mj_step`` integrates
    ``m q'' = kp (target - q) - damping q'`` (gravity compensated), so moves take time
    and an underdamped axis rings (settling vibration) before it settles. Gains per axis
    kind: linear in N/m and N s/m, angular in N m/rad and N m s/rad."""

    effect_name: ClassVar[str] = "servo_dynamics"
    uses_dynamics: ClassVar[bool] = True
    kp_linear: float = Field(default=2000.0, gt=0)
    damping_linear: float = Field(default=60.0, ge=0)
    kp_angular: float = Field(default=20.0, gt=0)
    damping_angular: float = Field(default=0.2, ge=0)
    timestep_s: float = Field(default=0.001, gt=0, le=0.01)

    def setup(self, model: mujoco.MjModel) -> None:
        import mujoco

        m = model
        m.opt.timestep = self.timestep_s
        for name in ("x", "y", "pan", "tilt", "turntable"):
            linear = name in ("x", "y")
            kp = self.kp_linear if linear else self.kp_angular
            kv = self.damping_linear if linear else self.damping_angular
            a = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, name)
            j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
            m.actuator_gainprm[a, 0] = kp
            m.actuator_biasprm[a, 1] = -kp
            m.actuator_biasprm[a, 2] = 0.0
            m.dof_damping[m.jnt_dofadr[j]] = kv


@_register
class Backlash(Effect):
    """Lost motion between motor and axis: the axis stays put until the motor has taken
    up a dead band of ``width`` (per joint: mm for x/y, degrees for pan/tilt/turntable),
    then follows it at the band's edge, so an axis approached from the two sides stops
    ``width`` apart."""

    effect_name: ClassVar[str] = "backlash"
    width: dict[str, float] = Field(default_factory=lambda: {"x": 0.2})

    @field_validator("width")
    @classmethod
    def _joints(cls, v: dict[str, float]) -> dict[str, float]:
        bad = sorted(set(v) - {"x", "y", "pan", "tilt", "turntable"})
        if bad:
            raise ValueError(f"unknown joints {bad}; use x, y, pan, tilt, turntable")
        return v

    def width_in_joint_unit(self, joint: str) -> float:
        """The dead band of ``joint`` in its unit: mm for x/y, rad for the others."""
        w = self.width.get(joint, 0.0)
        return w if joint in ("x", "y") else math.radians(w)

    def filter_output(self, joint: str, motor: float, previous: float) -> float:
        half = self.width_in_joint_unit(joint) / 2
        return min(max(previous, motor - half), motor + half)


@_register
class Flicker(Effect):
    """Hub lights' intensity ``1 + amplitude * sin(2 pi frequency_hz t + phase) +
    N(0, jitter)`` at rig time ``t`` (mains lamps flicker at twice the line frequency)."""

    effect_name: ClassVar[str] = "flicker"
    amplitude: float = Field(default=0.1, ge=0, le=1)
    frequency_hz: float = Field(default=100.0, ge=0)
    phase_rad: float = 0.0
    jitter: float = Field(default=0.0, ge=0)

    def light_scale(self, t_s: float, rng: np.random.Generator) -> float:
        s = 1.0 + self.amplitude * math.sin(2 * math.pi * self.frequency_hz * t_s + self.phase_rad)
        if self.jitter > 0:
            s += float(rng.normal(0.0, self.jitter))
        return max(s, 0.0)


class EffectConfig(BaseModel):
    """One entry of a scene's ``effects:``; ``name`` picks the stage, other keys are its
    parameters (checked by the stage's own model, see :func:`effect_problems`)."""

    model_config = ConfigDict(extra="allow", frozen=True)
    name: str


def _make(entry: BaseModel) -> Effect:
    data: dict[str, Any] = entry.model_dump()
    cls = EFFECTS.get(data["name"])
    if cls is None:
        raise ConfigError(f"unknown effect {data['name']!r}; known: {', '.join(sorted(EFFECTS))}")
    return cls.model_validate(data)


def effect_problems(entries: Sequence[BaseModel]) -> list[tuple[tuple[str | int, ...], str, bool]]:
    """``(loc, message, at_key)`` of every problem in a list of effect entries (``loc``
    relative to the list; ``at_key``: an unknown key): unknown names, stages listed twice,
    bad parameters."""
    out: list[tuple[tuple[str | int, ...], str, bool]] = []
    seen: set[str] = set()
    for i, entry in enumerate(entries):
        name = str(entry.model_dump().get("name"))
        if name not in EFFECTS:
            out.append(((i, "name"), f"unknown effect {name!r}; known: "
                        f"{', '.join(sorted(EFFECTS))}", False))
            continue
        if name in seen:
            out.append(((i, "name"), f"effect {name!r} listed twice", False))
        seen.add(name)
        try:
            _make(entry)
        except ValidationError as exc:
            for err in exc.errors():
                cause = (err.get("ctx") or {}).get("error")
                if isinstance(cause, FieldError):
                    out += [((i, *err["loc"], *sub), m, k) for sub, m, k in cause.problems]
                    continue
                msg = err["msg"].removeprefix("Value error, ")
                unknown = err["type"] == "extra_forbidden"
                if unknown:
                    msg = f"unknown parameter of effect {name!r}"
                out.append(((i, *err["loc"]), msg, unknown))
    return out


class EffectStack:
    """The scene's effects, instantiated, with per-hook lists of the effects that
    implement each hook (so hooks no listed effect implements are never called)."""

    def __init__(self, entries: Iterable[BaseModel]) -> None:
        self.effects: list[Effect] = sorted((_make(e) for e in entries),
                                            key=lambda e: type(e).order)
        self.by_hook: dict[str, list[Effect]] = {
            h: [e for e in self.effects if overrides(e, h)] for h in HOOKS
        }
        self.dynamic = any(type(e).uses_dynamics for e in self.effects)

    @property
    def names(self) -> list[str]:
        return [e.name for e in self.effects]

    def get(self, name: str) -> Effect | None:
        for e in self.effects:
            if e.name == name:
                return e
        return None

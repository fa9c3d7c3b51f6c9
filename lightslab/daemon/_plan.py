"""The frozen, ordered plan of a scan: one :class:`Step` per image, the slabs, the
geometry that turns joint positions into camera poses, and ``estimate_duration``.

Frames and units
----------------
* Joints are in mm for ``x``/``y`` and rad for ``pan``/``tilt``/``turntable``, as the
  drivers take them (``joint_unit``) and as the calibration's pose columns
  ``x_mm, y_mm, pan_rad, tilt_rad`` are.
* The calibration's reference frame ``ref`` is the camera's OpenCV frame at home
  (:mod:`lightslab.calibration`). The daemon's **world** frame, in mm: origin at the foot
  of the perpendicular from the home centre of projection to the turntable axis (the
  object centre), ``z`` along the turntable axis (its positive rotation sense), ``y``
  horizontal from the home camera towards the axis, ``x = y x z``. On the sim rig it is the
  simulation's world frame.
* Slab ``k`` is stored in the *object* frame of orientation ``k``: the world rotated by
  the turntable angle about ``z`` (as ``sim render-slab`` writes it), so slabs of
  different orientations are the object seen from four sides. The keystone maps depend
  only on the camera pose in the world, so maps repeat across orientations.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lightslab.calibration import GantryGeometry, GantryNominal, LensModel, aim
from lightslab.drivers import JOINTS, RigDevices, SoftLimitError, joint_unit
from lightslab.lightfield import F64, LightSlab, Quad

from ._recipe import Recipe


def _rot_z(theta_rad: float) -> F64:
    c, s = math.cos(theta_rad), math.sin(theta_rad)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    return T


@dataclass(frozen=True)
class ScanGeometry:
    """Gantry kinematics (calibrated or nominal) in the daemon's world frame (mm)."""

    gantry: GantryGeometry
    T_world_ref: F64
    source: str

    @classmethod
    def from_gantry(cls, gantry: GantryGeometry, source: str) -> ScanGeometry:
        d = np.asarray(gantry.turntable_dir, dtype=np.float64)
        d = d / np.linalg.norm(d)
        p = np.asarray(gantry.turntable_point_mm, dtype=np.float64)
        origin = p - (p @ d) * d  # foot of the perpendicular from the home COP (ref origin)
        ey = origin / np.linalg.norm(origin)
        ex = np.cross(ey, d)
        T_ref_world = np.eye(4)
        T_ref_world[:3, 0], T_ref_world[:3, 1], T_ref_world[:3, 2] = ex, ey, d
        T_ref_world[:3, 3] = origin
        return cls(gantry, np.linalg.inv(T_ref_world), source)

    @classmethod
    def nominal(cls, standoff_mm: float = 500.0) -> ScanGeometry:
        n = GantryNominal(turntable_point_mm=(0.0, 0.0, float(standoff_mm)))
        return cls.from_gantry(GantryGeometry.nominal(n), f"nominal (standoff {standoff_mm:g} mm)")

    @classmethod
    def load(cls, path: str | Path) -> ScanGeometry:
        return cls.from_gantry(GantryGeometry.load(path), str(path))

    def poses_array(self, joints: Mapping[str, float]) -> F64:
        return np.array([[joints.get("x", 0.0), joints.get("y", 0.0),
                          joints.get("pan", 0.0), joints.get("tilt", 0.0),
                          joints.get("turntable", 0.0)]])

    def T_world_cam(self, joints: Mapping[str, float]) -> F64:
        """Camera-to-world (OpenCV camera axes, mm) at joint positions (mm, rad)."""
        return self.T_world_ref @ self.gantry.T_ref_cam(self.poses_array(joints))[0]

    def to_ref(self, p_world_mm: Sequence[float]) -> F64:
        return (np.linalg.inv(self.T_world_ref) @ np.r_[np.asarray(p_world_mm, float), 1.0])[:3]

    def carriage_point(self, x_mm: float, y_mm: float) -> F64:
        """World position (mm) of the home centre of projection moved by the carriage."""
        off = x_mm * self.gantry.x_axis + y_mm * self.gantry.y_axis
        return (self.T_world_ref @ np.r_[off, 1.0])[:3]

    def aim(self, x_mm: float, y_mm: float, target_world_mm: Sequence[float]) -> tuple[float, float]:
        """Pan, tilt (rad) that put ``target_world_mm`` on the optical axis from (x, y)."""
        return aim(self.gantry, x_mm, y_mm, self.to_ref(target_world_mm))

    def slab_world(self, recipe: Recipe) -> LightSlab:
        """The recipe's slab in the world frame: uv on the gantry plane over the uv travel,
        st through the object centre, parallel to the gantry plane."""
        s = recipe.slab
        (x0, x1), (y0, y1) = s.uv_x_mm, s.uv_y_mm
        uv = [self.carriage_point(x, y) for x, y in ((x0, y0), (x1, y0), (x1, y1), (x0, y1))]
        e_s = uv[1] - uv[0] if x1 > x0 else self.carriage_point(1, 0) - self.carriage_point(0, 0)
        e_t = uv[3] - uv[0] if y1 > y0 else self.carriage_point(0, 1) - self.carriage_point(0, 0)
        e_s, e_t = e_s / np.linalg.norm(e_s), e_t / np.linalg.norm(e_t)
        w, h = s.st_size_mm[0] / 2, s.st_size_mm[1] / 2
        c = s.st_centre_mm[0] * e_s + s.st_centre_mm[1] * e_t
        st = [c - w * e_s - h * e_t, c + w * e_s - h * e_t, c + w * e_s + h * e_t,
              c - w * e_s + h * e_t]
        if x1 == x0 or y1 == y0:  # a line or a point of camera positions: a nominal quad
            base = uv[0]
            uv = [base + a * e_s + b * e_t for a, b in ((-0.5, -0.5), (0.5, -0.5), (0.5, 0.5),
                                                        (-0.5, 0.5))]
        tex = [[0, 0], [1, 0], [1, 1], [0, 1]]
        h4 = [[*p, 1.0] for p in uv], [[*p, 1.0] for p in st]
        return LightSlab(uv=Quad(np.asarray(h4[0]), tex, name=f"{recipe.name} uv"),
                         st=Quad(np.asarray(h4[1]), tex, name=f"{recipe.name} st"),
                         uv_samples=recipe.uv_samples, st_samples=recipe.st_samples,
                         name=recipe.name)

    def slab_object(self, recipe: Recipe, turntable_deg: float) -> LightSlab:
        """The world slab expressed in the object frame of one orientation."""
        sw = self.slab_world(recipe)
        R = _rot_z(-math.radians(turntable_deg))
        label = f"{recipe.name} turntable {turntable_deg:g} deg"
        return LightSlab(uv=Quad(sw.uv.corners_xyzw @ R.T, sw.uv.tex, name=f"{label} uv"),
                         st=Quad(sw.st.corners_xyzw @ R.T, sw.st.tex, name=f"{label} st"),
                         uv_samples=sw.uv_samples, st_samples=sw.st_samples, name=label)


@dataclass(frozen=True)
class Step:
    """One image of the plan: orientation ``k`` (0-based), uv sample ``(iv, iu)`` and the
    commanded joint targets (mm for x/y, rad for the others)."""

    index: int
    k: int
    iv: int
    iu: int
    turntable_rad: float
    x_mm: float
    y_mm: float
    pan_rad: float
    tilt_rad: float

    def pose(self) -> dict[str, float]:
        """The joint targets as the drivers take them (mm, rad)."""
        return {"x": self.x_mm, "y": self.y_mm, "pan": self.pan_rad, "tilt": self.tilt_rad,
                "turntable": self.turntable_rad}

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Step:
        d = dict(d)
        for axis in ("x", "y"):  # journals written before the joints went to mm
            if f"{axis}_m" in d and f"{axis}_mm" not in d:
                d[f"{axis}_mm"] = float(d.pop(f"{axis}_m")) * 1e3
        return cls(**{k: d[k] for k in cls.__dataclass_fields__})


@dataclass(frozen=True)
class Plan:
    """The frozen, ordered steps of a scan and the slabs they fill."""

    steps: tuple[Step, ...]
    slabs: tuple[LightSlab, ...]

    def __len__(self) -> int:
        return len(self.steps)


def grid_order(nu: int, nv: int, n_orient: int, order: str) -> list[tuple[int, int, int]]:
    """``(k, iv, iu)`` in scan order. Serpentine: columns alternate direction row by row
    and rows alternate direction orientation by orientation, so consecutive images are
    neighbours and an orientation starts where the last one ended."""
    out: list[tuple[int, int, int]] = []
    row = 0
    for k in range(n_orient):
        rows = range(nv) if (order == "raster" or k % 2 == 0) else range(nv - 1, -1, -1)
        for iv in rows:
            cols = range(nu) if (order == "raster" or row % 2 == 0) else range(nu - 1, -1, -1)
            out.extend((k, iv, iu) for iu in cols)
            row += 1
    return out


def place_camera(geometry: ScanGeometry, u_mm: float, v_mm: float,
                 recipe: Recipe) -> tuple[float, float, float, float]:
    """Joint targets ``(x_mm, y_mm, pan_rad, tilt_rad)`` that put the centre of projection
    on the uv sample at carriage offset ``(u_mm, v_mm)`` with the optical axis on the aim
    target. On a head whose centre of projection is off the pan and tilt axes (a
    calibrated geometry says by how much), aiming moves the camera by millimetres, and
    every capture would then hold rays from beside its uv sample; the carriage makes up
    for it (a few fixed-point steps: the correction is small against the travel)."""
    want = geometry.carriage_point(u_mm, v_mm)
    x, y = u_mm, v_mm
    if recipe.aim.policy != "object_centre":
        return x, y, 0.0, 0.0
    o = geometry.carriage_point(0.0, 0.0)
    A = np.stack([geometry.carriage_point(1.0, 0.0) - o, geometry.carriage_point(0.0, 1.0) - o], 1)
    pan = tilt = 0.0
    for _ in range(6):
        pan, tilt = geometry.aim(x, y, recipe.aim.target_mm)
        C = geometry.T_world_cam({"x": x, "y": y, "pan": pan, "tilt": tilt})[:3, 3]
        d, *_ = np.linalg.lstsq(A, C - want, rcond=None)
        x, y = x - float(d[0]), y - float(d[1])
        if abs(d[0]) + abs(d[1]) < 1e-4:  # 0.1 um
            break
    return x, y, pan, tilt


def build_plan(recipe: Recipe, geometry: ScanGeometry) -> Plan:
    """Every step of ``recipe``: carriage at the uv sample, pan/tilt aimed per the
    recipe's policy (computed once per uv sample, reused for every orientation)."""
    nu, nv = recipe.uv_samples
    (x0, x1), (y0, y1) = recipe.slab.uv_x_mm, recipe.slab.uv_y_mm
    xs = np.linspace(x0, x1, nu) if nu > 1 else np.array([(x0 + x1) / 2])
    ys = np.linspace(y0, y1, nv) if nv > 1 else np.array([(y0 + y1) / 2])
    aims: dict[tuple[int, int], tuple[float, float, float, float]] = {}
    steps = []
    for i, (k, iv, iu) in enumerate(grid_order(nu, nv, len(recipe.turntable_deg), recipe.order)):
        if (iv, iu) not in aims:
            aims[(iv, iu)] = place_camera(geometry, float(xs[iu]), float(ys[iv]), recipe)
        x_mm, y_mm, pan, tilt = aims[(iv, iu)]
        steps.append(Step(i, k, iv, iu, math.radians(recipe.turntable_deg[k]),
                          x_mm, y_mm, pan, tilt))
    slabs = tuple(geometry.slab_object(recipe, a) for a in recipe.turntable_deg)
    return Plan(tuple(steps), slabs)


def check_soft_limits(plan: Plan, devices: RigDevices) -> None:
    """Every commanded target within its joint's soft limits, before anything moves."""
    for name in JOINTS:
        lo, hi = devices.joints[name].limits
        vals = np.array([s.pose()[name] for s in plan.steps])
        bad = np.flatnonzero(~np.isfinite(vals) | (vals < lo) | (vals > hi))
        if bad.size:
            s = plan.steps[int(bad[0])]
            raise SoftLimitError(
                name, "soft_limit",
                f"{devices.path}: step {s.index} (orientation {s.k + 1}, iv {s.iv}, iu {s.iu}) "
                f"wants {vals[bad[0]]:.6g} {joint_unit(name)}, outside [{lo:.6g}, {hi:.6g}] "
                f"({bad.size} step(s) out of range)")


# -- duration ------------------------------------------------------------------------------
def trapezoid_s(distance: float, v_max: float, a_max: float) -> float:
    """Duration of a rest-to-rest trapezoidal (or triangular) move."""
    d = abs(distance)
    if d == 0.0:
        return 0.0
    if d * a_max <= v_max * v_max:  # never reaches v_max
        return 2.0 * math.sqrt(d / a_max)
    return d / v_max + v_max / a_max


@dataclass(frozen=True)
class StepCosts:
    """Wall-clock and CPU costs (seconds) that :func:`estimate_duration` adds to what it
    models.

    Modelled, not here: every joint's trapezoidal motion (as the drivers command it and
    the twins run it), the settle dwell, and the wait for the first frame exposed after the
    settle, all in the rig's clock (divided by the time scale on a sim rig); the keystone
    cache's misses; the worker pool's queue.

    **Measured**, these fields: the fixed costs of the software around the devices. The
    defaults were measured with ``benchmarks/scan.py`` (which prints a fit per scan: the
    engine's move and capture overheads, the daemon's contention) and by timing the pieces
    alone (CPU per thread), on the 2-core development machine with nothing else running,
    sim rig ``configs/rigs/sim.yaml`` (wire-protocol twins and the MuJoCo renderer on EGL,
    in the daemon's process). They are machine and rig specific: on real hardware or
    another machine measure them again and pass ``dataclasses.replace(StepCosts(), ...)``.
    The machine being shared is not modelled: with other processes busy on the same two
    cores the fixed costs per image measured 30-70 % higher, and scans dominated by them
    (high time scales) took up to that much longer than estimated.

    Two budgets per step. *Latency*: the step loop's waits on the devices
    (``*_overhead_s``, beyond the modelled motion and frames). *CPU*: the step loop, the
    drivers, the twins (on a sim rig) and the worker pool share :attr:`cpu_cores` cores,
    so a step cannot take less than its share of that work (``*_cpu_s``). A step takes
    about the larger of the two.
    """

    #: Latency per move beyond the slowest joint's profile: sending the targets (a Modbus
    #: write, a GRBL line and its ``ok``, the Dynamixel torque reads and sync write), the
    #: twins' start lag, the settle poll's latency (status round trips every 4 ms), the
    #: position read-back.
    move_overhead_s: float = 0.017
    #: Latency per capture beyond the frame wait: dropping the stale buffers, rendering
    #: the frame (the sim camera renders at the rig camera's resolution), colour conversion.
    capture_overhead_s: float = 0.010
    #: Latency per step of the step loop's own work: the interlock and light reads before
    #: and after the capture, the boundary checks, the hand-off to the pool.
    step_overhead_s: float = 0.002
    #: CPU per step of the device traffic outside the settle poll (send, read-back, safety
    #: reads, the capture with its render), both ends of each link (drivers and twins).
    step_cpu_s: float = 0.018
    #: CPU of the settle poll as a share of the move's wall time (five status round trips,
    #: about 3 ms of CPU, every ~7 ms).
    poll_cpu_share: float = 0.4
    #: CPU per image in the pool besides reprojection: the raw PNG and its sidecar, the
    #: store (chunk, checksum, manifest), the journal commit, progress, zarr's IO thread.
    pool_cpu_s: float = 0.012
    #: The part of :attr:`pool_cpu_s` a recipe with ``keep_raw: false`` saves.
    raw_cpu_s: float = 0.004
    #: Wall time per image in the pool waiting on the disk (fsyncs of the chunk, the
    #: manifest, the raw PNG and sidecar, the journal): it holds a worker, not the lock.
    store_io_s: float = 0.012
    #: CPU of one reprojection (the keystone remap of an image), fixed part and per
    #: million st samples.
    reprojection_cpu_s: float = 0.0006
    reprojection_cpu_s_per_msample: float = 0.03
    #: CPU of one keystone map built (rays, pixel maps, the area filter's supersampled
    #: maps), fixed part and per million st samples; once per uv pose while it stays in
    #: the runner's cache of :attr:`keystone_cache` maps.
    keystone_build_cpu_s: float = 0.007
    keystone_build_cpu_s_per_msample: float = 0.2
    #: The share of a keystone build's CPU that the next step waits for on top of its
    #: share of the cores: a build holds the interpreter lock in many short stretches
    #: (numpy on small arrays, the lens projection) that the step loop's device traffic
    #: queues behind. Measured as the step time a build adds (scans with a cache of one
    #: map against the default cache, 256^2 st at 100x: 7.6 ms a build, of which the
    #: cores account for 3).
    keystone_build_serial_share: float = 0.23
    #: Once per scan: the runner's start (store opened, camera configured) and its finish
    #: (pool drained, store metadata, journal states), besides the last images and the park.
    scan_fixed_s: float = 0.15
    #: Once, the first capture after the daemon opened the rig: on the sim rig the
    #: renderer's EGL context and scene upload (a real camera's stream start is similar).
    first_capture_s: float = 0.37
    #: Cores the daemon's CPU work spreads over (default: all of this machine's). The
    #: defaults above were fitted with the 2-core machine otherwise idle; other processes
    #: on the same cores leave fewer, and every overhead grows (see :class:`StepCosts`).
    cpu_cores: float | None = None
    #: Capacity of the runner's keystone-map cache (``KeystoneCache``).
    keystone_cache: int = 128


def _joint_profiles(devices: RigDevices) -> dict[str, tuple[float, float]]:
    """(v_max, a_max) per joint as the drivers command them and the twins run them: GRBL
    moves every axis of a line at the slowest axis's feed; Dynamixel profiles are
    quantised to the servo's register units (0.229 rev/min, 214.577 rev/min^2); a Modbus
    drive runs the rig file's profile. Missing values: the drivers' and twins' defaults."""
    joints = devices.joints
    grbl_v = [j.velocity for j in joints.values() if j.backend == "grbl" and j.velocity]
    out: dict[str, tuple[float, float]] = {}
    for name in JOINTS:
        j = joints.get(name)
        if j is None:
            continue
        if j.backend == "dynamixel":
            v_units = max(1, round((j.velocity or 2.0) * 60.0 / (2 * math.pi) / 0.229))
            a_units = max(1, round((j.acceleration or 8.0) * 3600.0 / (2 * math.pi) / 214.577))
            out[name] = (v_units * 0.229 * 2 * math.pi / 60.0,
                         a_units * 214.577 * 2 * math.pi / 3600.0)
            continue
        v = (min(grbl_v) if grbl_v else None) if j.backend == "grbl" else j.velocity
        a = j.acceleration
        if v is None or a is None:
            from lightslab.simulation.twins import default_joint_specs

            spec = {s.name: s for s in default_joint_specs()}.get(name)
            v = v or (spec.v_max if spec else 0.1)
            a = a or (spec.a_max if spec else 4.0 * v)
        out[name] = (float(v), float(a))
    return out


def _keystone_builds(plan: Plan, capacity: int) -> list[bool]:
    """Per step, whether the runner's LRU cache of keystone maps (keyed by the pose
    without the turntable) has to build the map."""
    cache: dict[tuple[float, ...], None] = {}
    out = []
    for s in plan.steps:
        key = (round(s.x_mm, 6), round(s.y_mm, 6), round(s.pan_rad, 9), round(s.tilt_rad, 9))
        hit = key in cache
        if hit:
            del cache[key]  # re-inserted below: most recently used last
        elif len(cache) >= capacity:
            del cache[next(iter(cache))]
        cache[key] = None
        out.append(not hit)
    return out


def _softmax(a: float, b: float, p: float = 4.0) -> float:
    """About max(a, b), a little more where the two are close (neither budget has the
    lock or the devices to itself then)."""
    return (a**p + b**p) ** (1.0 / p) if a > 0 or b > 0 else 0.0


def estimate_duration(plan: Plan, recipe: Recipe, devices: RigDevices, time_scale: float = 1.0,
                      costs: StepCosts | None = None, fps: float | None = None,
                      start_pose: Mapping[str, float] | None = None,
                      first_scan: bool = True) -> dict[str, float]:
    """Predicted wall time of a scan, from ``start_scan`` until parked, in seconds by part.

    Built from the motion profiles, the settle, the exposure and the reprojection:

    * **move**: per step the slowest joint's rest-to-rest trapezoid from the previous
      target (the joints move together; profiles from :func:`_joint_profiles`) plus
      :attr:`StepCosts.move_overhead_s`. The first move starts at ``start_pose`` (mm, rad;
      default home, all zero, where a freshly started daemon stands).
    * **settle**: the recipe's dwell.
    * **capture**: the camera exposes frames at ``fps`` (default the rig file's) whether
      or not anyone reads them, and the capture takes the first frame *starting* after
      the settle: on average half a frame interval, then the exposure; plus
      :attr:`StepCosts.capture_overhead_s`, and :attr:`StepCosts.first_capture_s` once when
      ``first_scan`` (the daemon's first scan since it opened the rig).
    * **overhead**: :attr:`StepCosts.step_overhead_s` per step.
    * **contention**: per step, how much the step's CPU work (the step loop's device
      traffic, the settle poll, and the pool's work on an image: reprojection, a keystone
      map for each uv pose not in the runner's cache, the store) spread over
      :attr:`StepCosts.cpu_cores` exceeds the step's latency above (a smooth maximum of
      the two; see :class:`StepCosts`), plus the part of the previous image's keystone
      build that holds the interpreter lock (:attr:`StepCosts.keystone_build_serial_share`).
    * **pipeline**: the pool (``recipe.reprojection.workers`` threads) overlaps the next
      move; the step loop waits only when more than twice that many images are in flight
      (simulated FIFO, each image holding a worker for its CPU work plus the disk waits).
    * **start**, **finish**: half of :attr:`StepCosts.scan_fixed_s` each; the finish also
      waits for the last images' processing.
    * **park**: x, y, pan and tilt back to zero (the turntable stays), as the daemon parks.

    Times in the rig's clock (motion, dwell, frames) are divided by ``time_scale`` (a sim
    rig's twins run that much faster); the :class:`StepCosts` are wall or CPU seconds,
    measured (see there). ``total_s`` is the sum of the other parts."""
    c = costs or StepCosts()
    ts = float(time_scale)
    if not ts > 0:
        raise ValueError(f"time_scale must be > 0, got {time_scale}")
    prof = _joint_profiles(devices)
    cam = devices.config.camera
    fps = fps or (cam.fps if cam is not None and cam.fps else 30.0)
    frame_wait_s = (0.5 / fps + recipe.camera.exposure_s) / ts
    dwell_s = recipe.settle.dwell_s / ts
    prev = {n: float((start_pose or {}).get(n, 0.0)) for n in prof}
    ns, nt = recipe.st_samples
    msamples = ns * nt / 1e6
    pool_cpu = (c.pool_cpu_s - (0.0 if recipe.keep_raw else c.raw_cpu_s)
                + c.reprojection_cpu_s + c.reprojection_cpu_s_per_msample * msamples)
    build_cpu = c.keystone_build_cpu_s + c.keystone_build_cpu_s_per_msample * msamples
    workers = max(1, recipe.reprojection.workers)
    cores = c.cpu_cores if c.cpu_cores is not None else float(os.cpu_count() or 1)
    if not cores > 0:
        raise ValueError(f"StepCosts.cpu_cores must be > 0, got {c.cpu_cores}")
    builds = _keystone_builds(plan, c.keystone_cache)
    free = [0.0] * workers  # when each worker is next free (wall s from the scan start)
    done_at: list[float] = []  # when each image is committed
    start = clock = c.scan_fixed_s / 2  # the runner's start; the other half at the finish
    move = settle = capture = overhead = contention = stall = 0.0
    work_prev = serial_prev = 0.0  # the pool's CPU on the previous image overlaps this step
    for i, s in enumerate(plan.steps):
        pose = s.pose()
        motion = max((trapezoid_s(pose[n] - prev[n], *prof[n]) for n in prof), default=0.0)
        prev = {n: pose.get(n, prev[n]) for n in prof}
        m = motion / ts + c.move_overhead_s
        cap = frame_wait_s + c.capture_overhead_s
        latency = m + dwell_s + cap + c.step_overhead_s
        cpu = (c.step_cpu_s + c.poll_cpu_share * m + work_prev) / cores
        extra = _softmax(latency, cpu) - latency + serial_prev
        if first_scan and i == 0:
            cap += c.first_capture_s
        move, settle, capture = move + m, settle + dwell_s, capture + cap
        overhead, contention = overhead + c.step_overhead_s, contention + extra
        clock += m + dwell_s + cap + c.step_overhead_s + extra
        work_prev = pool_cpu + (build_cpu if builds[i] else 0.0)
        serial_prev = c.keystone_build_serial_share * build_cpu if builds[i] else 0.0
        w = min(range(workers), key=free.__getitem__)  # the earliest free worker takes it
        free[w] = max(free[w], clock) + work_prev + c.store_io_s
        done_at.append(free[w])
        if i >= 2 * workers:  # the loop reaps while more than 2 * workers are in flight
            wait = max(0.0, done_at[i - 2 * workers] - clock)
            stall += wait
            clock += wait
    finish = max([clock, *done_at]) - clock + c.scan_fixed_s / 2
    back = {n: v for n, v in prev.items() if n != "turntable"}
    park = max((trapezoid_s(v, *prof[n]) for n, v in back.items()), default=0.0) / ts \
        + c.move_overhead_s
    total = start + move + settle + capture + overhead + contention + stall + finish + park
    return {"start_s": start, "move_s": move, "settle_s": settle, "capture_s": capture,
            "overhead_s": overhead, "contention_s": contention, "pipeline_s": stall,
            "finish_s": finish, "park_s": park, "total_s": total}


def lens_for_rig(rig_cfg: Any, intrinsics_path: str | Path | None) -> LensModel:
    """The lens: an mrcal ``.cameramodel`` when given, else the rig file's pinhole camera."""
    if intrinsics_path is not None:
        return LensModel.from_cameramodel(intrinsics_path)
    c = rig_cfg.camera
    return LensModel.pinhole(c.fx, c.fy, c.cx_px, c.cy_px, c.width, c.height)

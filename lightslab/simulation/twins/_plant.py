"""What the twins move: a :class:`Plant` (the simulated world's joints) driven through
trapezoidal velocity profiles in simulated time.

Units: joint positions in the joint's unit (millimetres for ``x``/``y``, radians for
``pan``/``tilt``/``turntable``, as the drivers use them); times are simulated seconds from
:class:`SimClock`.

The twins never place a joint directly: every move becomes a :class:`Trapezoid` segment
(accelerate at ``a_max``, cruise at ``v_max``, decelerate), so a move of ``d`` takes
``d / v_max + v_max / a_max`` seconds (or ``2 sqrt(d / a_max)`` when it never reaches
``v_max``), and ETAs seen over the wire are realistic. Simulated time runs ``time_scale``
times faster than the wall clock, so tests stay fast.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

JOINT_NAMES: tuple[str, ...] = ("x", "y", "pan", "tilt", "turntable")


@runtime_checkable
class Plant(Protocol):
    """The simulated world, seen as joints. Positions and targets in the joints' units
    (mm for x/y, rad for pan/tilt/turntable).

    ``set_joint_targets`` takes the profile's set-points; ``step(dt_s)`` advances the
    world by ``dt_s`` simulated seconds; ``joint_positions`` returns where the joints are
    (equal to the set-points for a kinematic world, lagging for one with servo dynamics).
    """

    def set_joint_targets(self, targets: Mapping[str, float]) -> None: ...

    def joint_positions(self) -> dict[str, float]: ...

    def step(self, dt_s: float) -> None: ...


class KinematicPlant:
    """The built-in world: joints sit exactly at their set-points (no dynamics)."""

    def __init__(self, joints: Sequence[str] = JOINT_NAMES) -> None:
        self._positions = dict.fromkeys(joints, 0.0)

    def set_joint_targets(self, targets: Mapping[str, float]) -> None:
        for name, value in targets.items():
            self._positions[name] = float(value)

    def joint_positions(self) -> dict[str, float]:
        return dict(self._positions)

    def step(self, dt_s: float) -> None:  # nothing lags in a kinematic world
        del dt_s


class SimClock:
    """Simulated seconds since creation, running ``time_scale`` times the wall clock."""

    def __init__(self, time_scale: float = 1.0) -> None:
        if time_scale <= 0:
            raise ValueError(f"time_scale must be > 0, got {time_scale}")
        self.time_scale = float(time_scale)
        self._t0 = time.monotonic()

    def now(self) -> float:
        return (time.monotonic() - self._t0) * self.time_scale

    def sleep(self, sim_s: float) -> None:
        """Sleep for ``sim_s`` simulated seconds (wall time ``sim_s / time_scale``)."""
        if sim_s > 0:
            time.sleep(sim_s / self.time_scale)

    def wall_s(self, sim_s: float) -> float:
        return sim_s / self.time_scale


@dataclass(frozen=True)
class Trapezoid:
    """A rest-to-rest move from ``p0`` to ``p1`` starting at simulated time ``t0``."""

    p0: float
    p1: float
    t0: float
    v_max: float
    a_max: float

    @property
    def _shape(self) -> tuple[float, float, float]:
        """(accel time, cruise time, peak speed)."""
        d = abs(self.p1 - self.p0)
        t_acc = self.v_max / self.a_max
        if self.a_max * t_acc * t_acc >= d:  # never reaches v_max: triangular profile
            t_acc = math.sqrt(d / self.a_max)
            return t_acc, 0.0, self.a_max * t_acc
        return t_acc, (d - self.a_max * t_acc * t_acc) / self.v_max, self.v_max

    @property
    def duration(self) -> float:
        t_acc, t_cruise, _ = self._shape
        return 2.0 * t_acc + t_cruise

    @property
    def t_end(self) -> float:
        return self.t0 + self.duration

    def at(self, t: float) -> tuple[float, float]:
        """(position, signed velocity) at simulated time ``t``."""
        t_acc, t_cruise, v_peak = self._shape
        sign = 1.0 if self.p1 >= self.p0 else -1.0
        tau = t - self.t0
        if tau <= 0:
            return self.p0, 0.0
        a = self.a_max
        if tau < t_acc:
            return self.p0 + sign * 0.5 * a * tau * tau, sign * a * tau
        d_acc = 0.5 * a * t_acc * t_acc
        if tau < t_acc + t_cruise:
            return self.p0 + sign * (d_acc + v_peak * (tau - t_acc)), sign * v_peak
        tau_dec = tau - t_acc - t_cruise
        if tau_dec < t_acc:
            d = d_acc + v_peak * t_cruise + v_peak * tau_dec - 0.5 * a * tau_dec * tau_dec
            return self.p0 + sign * d, sign * (v_peak - a * tau_dec)
        return self.p1, 0.0


@dataclass(frozen=True)
class Decel:
    """Braking from velocity ``v0`` at ``p0`` at rate ``a_max`` (a stop or a limit trip)."""

    p0: float
    v0: float
    t0: float
    a_max: float

    @property
    def t_end(self) -> float:
        return self.t0 + abs(self.v0) / self.a_max

    @property
    def p1(self) -> float:
        return self.p0 + math.copysign(self.v0 * self.v0 / (2 * self.a_max), self.v0)

    def at(self, t: float) -> tuple[float, float]:
        tau = min(max(t - self.t0, 0.0), abs(self.v0) / self.a_max)
        a = -math.copysign(self.a_max, self.v0)
        return self.p0 + self.v0 * tau + 0.5 * a * tau * tau, self.v0 + a * tau


@dataclass
class JointSpec:
    """One joint as the twins see it: hard travel (where the limit switches sit, mm or rad),
    default profile speed/acceleration, and where homing leaves it."""

    name: str
    travel: tuple[float, float]
    v_max: float
    a_max: float
    home: float = 0.0


@dataclass
class _JointState:
    spec: JointSpec
    segment: Trapezoid | Decel
    history: list[Trapezoid | Decel] = field(default_factory=list)
    limit_tripped: bool = False
    homed: bool = False


def default_joint_specs() -> list[JointSpec]:
    """The simulated rig's joints (the paper's 100 cm x 50 cm slab travel)."""
    return [
        JointSpec("x", (-500.0, 500.0), 200.0, 500.0),  # mm, mm/s, mm/s^2
        JointSpec("y", (-250.0, 250.0), 200.0, 500.0),
        JointSpec("pan", (math.radians(-80), math.radians(80)), 2.0, 8.0),
        JointSpec("tilt", (math.radians(-60), math.radians(60)), 2.0, 8.0),
        JointSpec("turntable", (math.radians(-400), math.radians(400)), 0.8, 2.0),
    ]


class MotionPlant:
    """Trapezoidal motion of every joint in simulated time, pushed into a :class:`Plant`.

    Thread-safe: several twins (each on its own thread) share one instance, so a pose
    reached through three protocols lands in one world. Moves beyond the hard travel stop
    at the travel end with the joint's limit switch tripped (cleared by the next move
    back inside, or by :meth:`clear_limit`).
    """

    def __init__(
        self,
        joints: Sequence[JointSpec] | None = None,
        plant: Plant | None = None,
        clock: SimClock | None = None,
        time_scale: float = 1.0,
    ) -> None:
        specs = list(joints) if joints is not None else default_joint_specs()
        self.clock = clock if clock is not None else SimClock(time_scale)
        self.plant: Plant = plant if plant is not None else KinematicPlant([s.name for s in specs])
        self._lock = threading.RLock()
        self.lock = self._lock  # held while a camera twin renders the world
        t = self.clock.now()
        self._joints = {
            s.name: _JointState(s, Trapezoid(s.home, s.home, t, s.v_max, s.a_max)) for s in specs
        }
        self._t_synced = t
        self._pending_trip: dict[str, float] = {}
        self.sync()

    # -- queries ------------------------------------------------------------------------
    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(self._joints)

    def spec(self, name: str) -> JointSpec:
        return self._state(name).spec

    def _state(self, name: str) -> _JointState:
        try:
            return self._joints[name]
        except KeyError:
            raise KeyError(f"no joint {name!r} in the simulated rig "
                           f"(have {', '.join(self._joints)})") from None

    def setpoint(self, name: str, t: float | None = None) -> tuple[float, float]:
        """Profile (position, velocity) of joint ``name`` at simulated time ``t`` (now)."""
        with self._lock:
            self._update_trips()
            t = self.clock.now() if t is None else t
            st = self._state(name)
            for seg in reversed([*st.history, st.segment]):
                if seg.t0 <= t:
                    return seg.at(t)
            return st.history[0].at(t) if st.history else st.segment.at(t)

    def position(self, name: str) -> float:
        """Actual position, from the world plant (lags the set-point with dynamics)."""
        with self._lock:
            self.sync()
            return self.plant.joint_positions()[name]

    def positions_at(self, t: float) -> dict[str, float]:
        """Set-point pose of every joint at simulated time ``t`` (for frame rendering)."""
        return {name: self.setpoint(name, t)[0] for name in self._joints}

    def velocity(self, name: str) -> float:
        return self.setpoint(name)[1]

    def is_moving(self, name: str) -> bool:
        with self._lock:
            self._update_trips()
            return self.clock.now() < self._state(name).segment.t_end

    def eta(self, name: str) -> float:
        """Simulated seconds until joint ``name`` comes to rest."""
        with self._lock:
            return max(0.0, self._state(name).segment.t_end - self.clock.now())

    def limit_tripped(self, name: str) -> bool:
        with self._lock:
            self._update_trips()
            return self._state(name).limit_tripped

    def homed(self, name: str) -> bool:
        return self._state(name).homed

    # -- commands -----------------------------------------------------------------------
    def move(
        self, name: str, target: float, v_max: float | None = None, a_max: float | None = None
    ) -> float:
        """Start a move of joint ``name`` to ``target`` (mm or rad); returns its duration (sim s).

        A move that would leave the hard travel is cut at the travel end and trips the
        limit switch there, as a real axis would. A new move replaces the old one from the
        current position (the kinematic model brakes instantly; good enough for twins).
        """
        with self._lock:
            st = self._state(name)
            self._update_trips()
            t = self.clock.now()
            p, _ = st.segment.at(t)
            lo, hi = st.spec.travel
            st.limit_tripped = False
            v = v_max if v_max and v_max > 0 else st.spec.v_max
            a = a_max if a_max and a_max > 0 else st.spec.a_max
            seg = Trapezoid(p, float(target), t, v, a)
            self._push(st, seg)
            if not lo <= target <= hi:
                # Where the limit switch stops it: the profile is cut at the travel end.
                self._pending_trip[name] = min(max(target, lo), hi)
            else:
                self._pending_trip.pop(name, None)
            return seg.duration

    def stop(self, name: str) -> None:
        """Brake joint ``name`` at its profile deceleration."""
        with self._lock:
            st = self._state(name)
            t = self.clock.now()
            p, v = st.segment.at(t)
            self._pending_trip.pop(name, None)
            if v == 0.0:
                self._push(st, Trapezoid(p, p, t, st.spec.v_max, st.spec.a_max))
            else:
                self._push(st, Decel(p, v, t, st.spec.a_max))

    def trip_limit(self, name: str) -> None:
        """Fault injection: the joint's limit switch trips now and it stops dead."""
        with self._lock:
            st = self._state(name)
            t = self.clock.now()
            p, _ = st.segment.at(t)
            self._pending_trip.pop(name, None)
            self._push(st, Trapezoid(p, p, t, st.spec.v_max, st.spec.a_max))
            st.limit_tripped = True

    def clear_limit(self, name: str) -> None:
        with self._lock:
            self._state(name).limit_tripped = False

    def home(self, name: str) -> float:
        """Move to the home position and mark the joint homed; returns the duration."""
        with self._lock:
            duration = self.move(name, self._state(name).spec.home)
            self._state(name).homed = True
            return duration

    def set_homed(self, name: str, homed: bool) -> None:
        with self._lock:
            self._state(name).homed = homed

    def sync(self) -> None:
        """Push the profile set-points into the world plant and step it to now."""
        with self._lock:
            self._update_trips()
            t = self.clock.now()
            self.plant.set_joint_targets({n: self.setpoint(n, t)[0] for n in self._joints})
            self.plant.step(max(0.0, t - self._t_synced))
            self._t_synced = t

    # -- internals ----------------------------------------------------------------------
    def _push(self, st: _JointState, seg: Trapezoid | Decel) -> None:
        st.history.append(st.segment)
        del st.history[:-32]  # enough for rendering frames a few exposures back
        st.segment = seg

    def _update_trips(self) -> None:
        """A move heading past the travel end stops where it crosses the end."""
        if not self._pending_trip:
            return
        t = self.clock.now()
        for name, end in list(self._pending_trip.items()):
            st = self._joints[name]
            seg = st.segment
            p, _ = seg.at(t)
            if (seg.p1 >= seg.p0 and p >= end) or (seg.p1 < seg.p0 and p <= end):
                # Find when the profile crossed the end (bisection on a monotone profile).
                lo_t, hi_t = seg.t0, t
                for _ in range(40):
                    mid = 0.5 * (lo_t + hi_t)
                    pm, _ = seg.at(mid)
                    crossed = pm >= end if seg.p1 >= seg.p0 else pm <= end
                    lo_t, hi_t = (lo_t, mid) if crossed else (mid, hi_t)
                self._push(st, Trapezoid(end, end, hi_t, st.spec.v_max, st.spec.a_max))
                st.limit_tripped = True
                del self._pending_trip[name]

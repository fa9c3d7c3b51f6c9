"""The report's data model: one measured setting of one knob (a :class:`Point`), the
knob's table (a :class:`Knob`), the Pareto front, and what the report says about noise.

A point is *never worth it* when another point of the same knob is at least as fast and
at least as accurate (and, where the knob has one, at least as good in its third figure:
the compression ratio), and strictly better in one of them.
"""

from __future__ import annotations

import math
import os
import platform
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

#: a figure whose runs spread by more than this, (max - min) / median, is called noisy
NOISY_SPREAD = 0.10


@dataclass
class Point:
    setting: str
    time: float  # the knob's cost, in Knob.time_unit
    accuracy: float  # in Knob.accuracy_unit; higher is better unless Knob says otherwise
    runs: int = 1  # how many timed runs the time is the median (or best) of
    spread: float | None = None  # (max - min) / median of the runs; None: not recorded
    extra: dict[str, Any] = field(default_factory=dict)  # further columns, in order
    third: float | None = None  # a third objective, higher is better (compression ratio)
    dominated: bool = False

    @property
    def noisy(self) -> bool:
        """Noisy: a spread over 10 %, or a single run (its noise is not known)."""
        return self.runs < 2 or self.spread is None or self.spread > NOISY_SPREAD

    def noise_note(self) -> str:
        if self.runs < 2:
            return "1 run: noise unknown"
        if self.spread is None:
            return f"{self.runs} runs, spread not recorded"
        return f"{self.runs} runs, spread {100 * self.spread:.0f} %" + (
            " NOISY" if self.spread > NOISY_SPREAD else "")


@dataclass
class Knob:
    name: str
    source: str  # benchmark(s) whose JSON the points come from
    time_unit: str
    accuracy_unit: str
    how: str  # how it was measured: statistic, runs, the baseline of the same run
    baseline: str  # the baseline setting or program, measured in the same run
    points: list[Point] = field(default_factory=list)
    higher_is_better: bool = True
    third_name: str | None = None
    notes: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        mark_pareto(self)

    @property
    def cost_only(self) -> bool:
        """A cost with no accuracy axis (simulation effects, driver latency): no front."""
        return not self.accuracy_unit


def _better_eq(a: Point, b: Point, higher: bool) -> tuple[bool, bool]:
    """(a at least as good as b in every objective, a strictly better in one)."""
    acc_ge = a.accuracy >= b.accuracy if higher else a.accuracy <= b.accuracy
    acc_gt = a.accuracy > b.accuracy if higher else a.accuracy < b.accuracy
    ge = [a.time <= b.time, acc_ge]
    gt = [a.time < b.time, acc_gt]
    if a.third is not None and b.third is not None:
        ge.append(a.third >= b.third)
        gt.append(a.third > b.third)
    return all(ge), any(gt)


def mark_pareto(knob: Knob) -> None:
    """Set ``dominated`` on every point that another point of the knob dominates; points
    with a missing time or accuracy (NaN: not measured, or the run faulted) are never on
    the front. An infinite PSNR is an exact reference (raw samples) and competes."""
    pts = knob.points
    if knob.cost_only:
        return

    def ok(p: Point) -> bool:
        return math.isfinite(p.time) and not math.isnan(p.accuracy)

    for p in pts:
        p.dominated = not ok(p) or any(
            q is not p and ok(q) and all(_better_eq(q, p, knob.higher_is_better)) for q in pts)


def front(knob: Knob) -> list[Point]:
    """The non-dominated points in order of time."""
    return sorted((p for p in knob.points if not p.dominated), key=lambda p: p.time)


def spread(values: list[float]) -> float | None:
    """(max - min) / median of ``values``; None for fewer than two."""
    if len(values) < 2:
        return None
    v = sorted(values)
    med = v[len(v) // 2] if len(v) % 2 else 0.5 * (v[len(v) // 2 - 1] + v[len(v) // 2])
    return (v[-1] - v[0]) / med if med > 0 else None


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine() -> dict[str, Any]:
    """The machine that measured: CPU model, cores, load, platform."""
    load = list(os.getloadavg()) if hasattr(os, "getloadavg") else None
    return {"cpu": cpu_model(), "cores": os.cpu_count(), "load_avg": load,
            "platform": platform.platform(), "python": platform.python_version()}

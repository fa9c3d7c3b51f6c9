"""One timing helper for every benchmark: repeated wall-clock runs and their summary.

Benchmarks run as scripts (``python benchmarks/NAME.py``), so their directory is on
``sys.path`` and they import this module as ``from _timing import Timing, time_runs``.

Times are wall-clock seconds from :func:`time.perf_counter`. A benchmark reports a speed as
``timing.ratio_to(baseline)``, the ratio of medians, with the baseline measured in the same run
so that both see the same machine load.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass


@dataclass(frozen=True)
class Timing:
    """Wall-clock seconds of each timed run (warm-up runs excluded), in run order."""

    runs_s: tuple[float, ...]

    def __post_init__(self) -> None:
        if not self.runs_s:
            raise ValueError("Timing needs at least one run")

    @property
    def median_s(self) -> float:
        return float(statistics.median(self.runs_s))

    @property
    def min_s(self) -> float:
        return float(min(self.runs_s))

    @property
    def max_s(self) -> float:
        return float(max(self.runs_s))

    @property
    def median_ms(self) -> float:
        return 1e3 * self.median_s

    @property
    def min_ms(self) -> float:
        return 1e3 * self.min_s

    @property
    def spread(self) -> float:
        """(max - min) / median: how much the load moved the runs (0 when steady)."""
        med = self.median_s
        return (self.max_s - self.min_s) / med if med > 0 else 0.0

    def ratio_to(self, baseline: Timing) -> float:
        """This median over ``baseline``'s median (> 1: slower than the baseline)."""
        base = baseline.median_s
        if base <= 0:
            raise ValueError("baseline median is 0 s: nothing to compare against")
        return self.median_s / base


def time_runs(fn: Callable[[], object], repeat: int = 5, warmup: int = 1) -> Timing:
    """Call ``fn`` ``warmup`` times untimed (compile, caches), then time ``repeat`` calls."""
    if repeat < 1:
        raise ValueError(f"repeat must be >= 1, got {repeat}")
    if warmup < 0:
        raise ValueError(f"warmup must be >= 0, got {warmup}")
    for _ in range(warmup):
        fn()
    runs: list[float] = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        runs.append(time.perf_counter() - t0)
    return Timing(tuple(runs))

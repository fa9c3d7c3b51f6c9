"""The daemon under load, on the sim rig through the wire-protocol twins and the MuJoCo
scene: ``GET /status`` at 200 requests/s for 30 s from a local client while a real scan
runs (latency, errors, and what it costs the scan), and ``estimate_duration`` against a
measured scan.

The load comes from another process (``tests/_loadgen.py`` run by a child Python), as a
local client would: its own CPU use is on the same two cores, but not on the daemon's
interpreter lock.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy.stats import trim_mean

from lightslab.daemon import (
    DEFAULT_SIM_RIG,
    DaemonService,
    DaemonState,
    Recipe,
    ScanRequest,
    Step,
    StepTimes,
    estimate_duration,
    load_recipe,
    plan_for,
)
from lightslab.daemon._api import ServerThread, ensure_token
from lightslab.drivers import load_rig_devices

REPO = Path(__file__).resolve().parents[1]
TESTS = Path(__file__).resolve().parent
FINAL = (DaemonState.DONE, DaemonState.FAULTED, DaemonState.ABORTED, DaemonState.ESTOPPED)

#: The load scan: the demo recipe (4 x 8 x 8 images, 128^2 st) at 8x, about 30 s here.
LOAD_TIME_SCALE = 8.0
RATE_HZ = 200.0
LOAD_S = 30.0

LOADGEN = """
import json, sys
sys.path.insert(0, sys.argv[1])
from _loadgen import run_load
print("ready", flush=True)
sys.stdin.readline()
r = run_load(sys.argv[2], float(sys.argv[3]), float(sys.argv[4]))
print(json.dumps({"p50_ms": r.p50_ms, "p99_ms": r.p99_ms, "max_ms": r.max_ms,
                  "errors": r.errors, "sent": r.sent, "got": len(r.latencies_ms),
                  "achieved_hz": r.achieved_hz, "summary": r.summary()}), flush=True)
"""


class RecordingService(DaemonService):
    """The daemon, keeping the step index of every committed image's times."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.by_step: dict[int, StepTimes] = {}

    def _on_commit(self, step: Step, done: int, tm: StepTimes) -> None:
        self.by_step[step.index] = tm
        super()._on_commit(step, done, tm)


def _run_scan(svc: RecordingService, recipe: Recipe, out: Path,
              on_started: Any = None) -> tuple[float, np.ndarray]:
    """Wall time from start_scan until done (parked), and each step's critical path
    (move + settle + capture, s) in plan order."""
    svc.by_step = {}
    t0 = time.perf_counter()
    svc.start_scan(ScanRequest(recipe=recipe.model_dump(mode="json"), out=str(out)))
    if on_started is not None:
        on_started()
    deadline = t0 + 300.0
    while svc.state not in FINAL:
        assert time.perf_counter() < deadline, f"scan still {svc.state.value} after 300 s"
        time.sleep(0.02)
    wall = time.perf_counter() - t0
    assert svc.state == DaemonState.DONE, f"scan ended {svc.state.value}: {svc.last_error}"
    assert len(svc.by_step) == recipe.n_images
    critical = np.array([svc.by_step[i].move_s + svc.by_step[i].settle_s
                         + svc.by_step[i].capture_s for i in range(recipe.n_images)])
    return wall, critical


def _load_round(svc: RecordingService, url: str, demo: Recipe, out: Path) -> tuple[str, list[str]]:
    """One measurement: unloaded scan A, loaded scan B, unloaded scan C. Returns the report
    and the bounds it broke (none: it passed)."""
    loader = subprocess.Popen([sys.executable, "-c", LOADGEN, str(TESTS), url, str(RATE_HZ),
                               str(LOAD_S)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                              text=True)
    try:
        assert loader.stdout is not None and loader.stdin is not None
        assert loader.stdout.readline().strip() == "ready"
        wall_a, crit_a = _run_scan(svc, demo, out / "a.lf")

        def go() -> None:
            assert loader.stdin is not None
            loader.stdin.write("go\n")
            loader.stdin.flush()

        wall_b, crit_b = _run_scan(svc, demo, out / "b.lf", on_started=go)
        stdout, _ = loader.communicate(timeout=LOAD_S + 30.0)
        load = json.loads(stdout.strip().splitlines()[-1])
        wall_c, crit_c = _run_scan(svc, demo, out / "c.lf")
    finally:
        if loader.poll() is None:
            loader.kill()
            loader.wait()
    unloaded = (wall_a + wall_c) / 2
    extra = len(crit_b) * trim_mean(crit_b - (crit_a + crit_c) / 2, 0.1)
    robust = (unloaded + extra) / unloaded
    report = (f"scans A {wall_a:.1f} s, B (loaded) {wall_b:.1f} s, C {wall_c:.1f} s: raw "
              f"{wall_b / unloaded:.3f}x, robust {robust:.3f}x (trimmed extra {extra:+.2f} s); "
              f"load: {load['summary']}")
    # Bounds that hold whatever the machine does are asserted at once.
    assert wall_b > LOAD_S * 0.9, f"the scan should last the load's 30 s: {report}"
    assert load["errors"] == 0, report
    assert load["got"] == load["sent"] == round(RATE_HZ * LOAD_S), report
    broken = [name for name, ok in (("p99 under 50 ms", load["p99_ms"] < 50.0),
                                    ("robust <= 1.05x", robust <= 1.05),
                                    ("raw <= 1.25x", wall_b / unloaded <= 1.25)) if not ok]
    return report, broken


@pytest.mark.slow
@pytest.mark.serial
def test_status_under_load_keeps_latency_and_scan_time(tmp_path: Path) -> None:
    """200 req/s of GET /status for 30 s during a ~30 s demo scan: p99 under 50 ms, no
    errors, and the scan no more than 5 % longer than without the load.

    The machine is shared (two cores, other test runs), so the comparison is made robust:
    the loaded scan B is bracketed by unloaded scans A and C of the same plan from the
    same start pose (a warm-up scan first parks the turntable where every scan ends), and
    the load's cost is the 10 %-trimmed mean of the per-step differences of the critical
    path, B minus the mean of A and C, times the number of steps: a systematic slowdown
    shows in every step, another process's occasional stall only in a few, which the trim
    drops. The raw duration ratio is reported and bounded loosely too.

    A round that breaks a timing bound is measured once more, and the second round must
    hold them all: what the daemon's handling of the load costs shows in both rounds, a
    burst of another process's work on the two cores in one. Errors and lost requests
    fail at once."""
    demo = load_recipe(REPO / "configs" / "recipes" / "demo.yaml")
    warm = demo.model_copy(update={"name": "warm", "uv_samples": (2, 2),
                                   "turntable_deg": [270.0]})
    state = tmp_path / "state"
    svc = RecordingService(DEFAULT_SIM_RIG, state, time_scale=LOAD_TIME_SCALE)
    svc.start()
    server = ServerThread(svc, ensure_token(state), "127.0.0.1", 0)
    url = server.start()
    reports: list[str] = []
    try:
        assert svc.state == DaemonState.READY, svc.last_error
        _run_scan(svc, warm, tmp_path / "warm.lf")  # JIT and caches warm, turntable at 270
        for attempt in range(2):
            out = tmp_path / f"round{attempt}"
            out.mkdir()
            report, broken = _load_round(svc, url, demo, out)
            reports.append(f"round {attempt + 1}: {report}" + (f" [broke: {', '.join(broken)}]"
                                                               if broken else ""))
            print(reports[-1])
            if not broken:
                break
    finally:
        server.stop()
        svc.close()
    assert not broken, "; ".join(reports)


@pytest.mark.serial
def test_estimate_duration_matches_a_small_sim_scan(tmp_path: Path) -> None:
    """estimate_duration (default StepCosts) within 10 % of a measured sim scan of a recipe
    that is not the demo: another grid, st size, dwell, orientations and time scale.

    Two scans on one daemon: the first from home with the renderer cold, the second from
    where the first parked (the turntable at 120 degrees) with it warm, each against its
    own estimate. The machine is shared and another process's stall only ever lengthens a
    scan, so one of the two within 10 % passes; a model biased either way fails both."""
    demo = load_recipe(REPO / "configs" / "recipes" / "demo.yaml")
    recipe = demo.model_copy(update={
        "name": "small", "uv_samples": (6, 4), "st_samples": (96, 64),
        "turntable_deg": [0.0, 120.0], "settle": demo.settle.model_copy(update={"dwell_s": 0.05})})
    time_scale = 8.0
    devices = load_rig_devices(DEFAULT_SIM_RIG)
    _, plan = plan_for(recipe, DEFAULT_SIM_RIG, devices)
    estimates = [
        estimate_duration(plan, recipe, devices, time_scale)["total_s"],
        estimate_duration(plan, recipe, devices, time_scale, first_scan=False,
                          start_pose={"turntable": plan.steps[-1].turntable_rad})["total_s"]]
    svc = RecordingService(DEFAULT_SIM_RIG, tmp_path / "state", time_scale=time_scale)
    svc.start()
    try:
        assert svc.state == DaemonState.READY, svc.last_error
        walls = [_run_scan(svc, recipe, tmp_path / f"{k}.lf")[0] for k in range(2)]
    finally:
        svc.close()
    errors = [100 * (e - w) / w for e, w in zip(estimates, walls, strict=True)]
    msg = (f"estimate {estimates[0]:.2f} / {estimates[1]:.2f} s, measured {walls[0]:.2f} / "
           f"{walls[1]:.2f} s: {errors[0]:+.1f} / {errors[1]:+.1f} %")
    print(msg)
    assert min(abs(e) for e in errors) <= 10.0, msg

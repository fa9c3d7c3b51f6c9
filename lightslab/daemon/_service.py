"""The daemon service: one rig, one journal, one scan at a time. It owns the state
machine, starts the runner's thread, answers the REST layer (:class:`Service`) with
immutable snapshots, and resumes interrupted scans on start.

Paths: ``STATE_DIR/journal.sqlite`` (the journal), ``STATE_DIR/token`` (the API token,
made by the REST layer), ``STATE_DIR/scans/`` (relative recipe outputs). Times: UNIX s.
"""

from __future__ import annotations

import datetime as _dt
import gc
import logging
import threading
import time
from collections import deque
from pathlib import Path
from typing import Any

from lightslab.calibration import GantryCalibrationError, LensError, LensModel
from lightslab.drivers import DeviceError, RigDevices, load_rig_devices
from lightslab.lightfield import LightFieldStore
from lightslab.simulation import load_rig

from . import _calibscan as cs
from ._engine import Engine, RigEngine, Stopped
from ._events import EventLog
from ._journal import Journal
from ._models import (
    DaemonState,
    Event,
    NotFound,
    RecipeError,
    ScanRecord,
    ScanRequest,
    StateConflict,
    Status,
)
from ._plan import (
    Plan,
    ScanGeometry,
    Step,
    build_plan,
    check_soft_limits,
    estimate_duration,
    lens_for_rig,
)
from ._recipe import Recipe, load_recipe, parse_recipe, validate_recipe
from ._rigs import DEFAULT_SIM_RIG
from ._runner import Control, DaemonMachine, ScanRunner, StepTimes

log = logging.getLogger("lightslab.daemon")

DEFAULT_SCENE = DEFAULT_SIM_RIG.parents[1] / "scenes" / "default.yaml"
RESUMABLE = {DaemonState.INTERRUPTED, DaemonState.FAULTED, DaemonState.ESTOPPED,
             DaemonState.PAUSED, DaemonState.READY, DaemonState.SCANNING, DaemonState.PAUSING,
             DaemonState.SUSPENDED, DaemonState.COMPLETING, DaemonState.ABORTING}


def _finite(obj: Any) -> Any:
    """JSON has no NaN: an unknown figure (e.g. a nominal geometry's rms) becomes null."""
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    if isinstance(obj, float) and obj != obj:
        return None
    return obj


def geometry_for(rig_path: str | Path, gantry_path: str | Path | None) -> ScanGeometry:
    if gantry_path is not None:
        return ScanGeometry.load(gantry_path)
    return ScanGeometry.nominal(load_rig(rig_path).gantry.standoff_mm)


def plan_for(recipe: Recipe, rig_path: str | Path, devices: RigDevices,
             gantry_path: str | Path | None = None,
             intrinsics_path: str | Path | None = None) -> tuple[ScanGeometry, Plan]:
    """The frozen plan, checked against the soft limits. A calibration's plan holds its
    first set (the lens set, or the gantry set when the recipe names a fitted lens)."""
    geometry = geometry_for(rig_path, gantry_path)
    if recipe.kind == "calibration":
        c = recipe.calibration
        assert c is not None
        board = cs.board_for(c.board)
        standoff = load_rig(rig_path).gantry.standoff_mm
        try:
            if c.lens is None:
                guess = lens_for_rig(load_rig(rig_path), intrinsics_path)
                steps = cs.steps_from_poses(0, cs.lens_poses(c, board, guess, standoff), 0)
            else:
                lens = LensModel.from_cameramodel(c.lens)
                steps = cs.steps_from_poses(1, cs.gantry_poses(c, board, lens, standoff), 0)
        except (LensError, GantryCalibrationError) as exc:
            raise RecipeError(f"calibration: {exc}") from exc
        plan = Plan(tuple(steps), ())
    else:
        plan = build_plan(recipe, geometry)
    check_soft_limits(plan, devices)
    return geometry, plan


def _fmt_step(s: Step) -> str:
    return (f"step {s.index}: orientation {s.k + 1} ({s.turntable_rad * 57.29577951308232:g} deg), "
            f"iv {s.iv}, iu {s.iu}: x {s.x_mm:.1f} mm, y {s.y_mm:.1f} mm, "
            f"pan {s.pan_rad * 57.29577951308232:.2f} deg, tilt {s.tilt_rad * 57.29577951308232:.2f} deg")


def dry_run_report(recipe_path: Path, rig_path: Path | None = None, out: Path | None = None,
                   time_scale: float = 1.0, gantry_path: Path | None = None) -> list[str]:
    """What ``lightslab scan RECIPE --dry-run`` prints: counts, first and last steps, the
    soft-limit check (raises before anything could move) and ``estimate_duration``."""
    rig_path = rig_path or DEFAULT_SIM_RIG
    recipe = load_recipe(recipe_path)
    devices = load_rig_devices(rig_path)
    geometry, plan = plan_for(recipe, rig_path, devices, gantry_path)
    simulated = any(j.port.startswith("twin:") for j in devices.config.joints.values())
    est = estimate_duration(plan, recipe, devices, time_scale if simulated else 1.0)
    nu, nv = recipe.uv_samples
    ns, nt = recipe.st_samples
    sim_note = f" (simulated, time scale {time_scale:g})" if simulated else ""
    if recipe.kind == "calibration":
        first = "lens" if plan.steps[0].k == 0 else "gantry"
        head = (f"recipe {recipe_path} ({recipe.name}): calibration, {len(plan)} {first} poses"
                + (" (the gantry set is planned after the lens fit)" if first == "lens" else ""))
    else:
        head = (f"recipe {recipe_path} ({recipe.name}): {len(recipe.turntable_deg)} "
                f"orientation(s) x {nu} x {nv} uv x {ns} x {nt} st = {len(plan)} images, "
                f"{recipe.order} order")
    lines = [
        head,
        f"rig {rig_path}{sim_note}; "
        f"geometry {geometry.source}",
        f"output {out or recipe.output}",
        "first " + _fmt_step(plan.steps[0]),
        "last  " + _fmt_step(plan.steps[-1]),
        f"soft limits: all {len(plan)} poses inside the rig's limits",
        "estimate_duration: " + ", ".join(f"{k[:-2]} {v:.1f} s" for k, v in est.items()
                                          if k != "total_s") + f"; total {est['total_s']:.1f} s",
    ]
    return lines


class DaemonService:
    """The daemon (see the module docstring). ``time_scale`` speeds up a sim rig's twins."""

    def __init__(self, rig_path: Path | str, state_dir: Path | str, *, time_scale: float = 1.0,
                 resume: bool = True, gantry_path: Path | str | None = None,
                 intrinsics_path: Path | str | None = None,
                 engine_factory: Any = None) -> None:
        self.rig_path = Path(rig_path)
        self.state_dir = Path(state_dir)
        self.time_scale = time_scale
        self.auto_resume = resume
        self.gantry_path = gantry_path
        self.intrinsics_path = intrinsics_path
        self.devices = load_rig_devices(self.rig_path)
        self.rig_cfg = load_rig(self.rig_path)
        self._engine_factory = engine_factory or (
            lambda scene: RigEngine(self.rig_path, time_scale=time_scale, scene=scene))
        self.engine: Engine | None = None
        self._engine_scene: str | None = None
        self._lock = threading.RLock()
        self._done_lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._control = Control()
        self._shutdown = threading.Event()
        self.scan_id: str | None = None
        self._recipe: Recipe | None = None
        self._done = 0
        self._total = 0
        self._current: Step | None = None
        self._steps = 0
        self._plan_estimate_s: float | None = None
        self._commit_times: deque[float] = deque(maxlen=32)
        self.last_error: str | None = None
        self._message = ""
        self.journal: Journal | None = None
        self.events: EventLog | None = None
        self.machine: DaemonMachine | None = None
        self.timings: list[StepTimes] = []

    # -- lifecycle ---------------------------------------------------------------------------
    def start(self) -> None:
        self.state_dir.mkdir(parents=True, exist_ok=True)
        self.journal = Journal(self.state_dir / "journal.sqlite")
        j = self.journal
        self.events = EventLog(first_id=j.last_event_id() + 1, clock_ids=True,
                               sink=lambda e: j.append_event(e) if e.kind == "transition" else None)
        self.machine = DaemonMachine(self._on_transition)
        unfinished = j.unfinished()
        for s in unfinished:
            j.set_state(s.id, DaemonState.INTERRUPTED)
        latest = unfinished[-1] if unfinished else None
        scene = None
        if latest is not None:
            scene = Recipe.model_validate(latest.recipe).scene
        try:
            self._open_engine(scene)
            self._home("daemon start")
        except DeviceError as exc:
            self._fault(exc)
            return
        # What is alive now (modules, the rig, the twins, the scene) lives as long as the
        # daemon: frozen, a full collection does not walk it, and such a walk (~0.1 s here)
        # would stall the scan and every /status client at once.
        gc.collect()
        gc.freeze()
        if latest is not None:
            self._send("found_interrupted", f"{len(unfinished)} interrupted scan(s), "
                       f"latest {latest.id} at {latest.images_done}/{latest.images_total}")
            self.scan_id = latest.id
            self._done, self._total = latest.images_done, latest.images_total
            if self.auto_resume:
                self.resume(latest.id)

    def close(self) -> None:
        """Stop: a running scan is left interrupted (resumed at the next start)."""
        self._shutdown.set()
        t = self._thread
        if t is not None:
            t.join(timeout=60.0)
        if self.engine is not None:
            self.engine.close()
            self.engine = None
        if self.journal is not None:
            self.journal.close()

    def _open_engine(self, scene: str | None) -> bool:
        """Open the rig (a sim rig's twins show ``scene``); True when newly opened."""
        simulated = any(j.port.startswith("twin:") for j in self.devices.config.joints.values())
        want = str(scene or DEFAULT_SCENE) if simulated else None
        if self.engine is not None and self._engine_scene == want:
            return False
        if self.engine is not None:
            self.engine.close()
            self.engine = None
        self.engine = self._engine_factory(want)
        self._engine_scene = want
        return True

    def _home(self, cause: str) -> None:
        assert self.engine is not None
        self._send("home", cause)
        self.engine.home()
        self._send("homed", "all joints homed")

    # -- state machine -----------------------------------------------------------------------
    def _on_transition(self, event: str, source: str, target: str, cause: str) -> None:
        log.info("%s -> %s (%s: %s)", source, target, event, cause)
        self._message = cause
        if self.events is not None:
            self.events.append("transition", {"event": event, "source": source, "target": target,
                                              "cause": cause, "scan_id": self.scan_id})
            self.events.append("progress", self.status().model_dump(mode="json"))

    def _send(self, event: str, cause: str) -> None:
        assert self.machine is not None
        with self._lock:
            self.machine.send(event, cause=cause)

    def _allowed(self, event: str) -> bool:
        assert self.machine is not None
        return any(e.id == event for e in self.machine.allowed_events)

    @property
    def state(self) -> DaemonState:
        return self.machine.state if self.machine is not None else DaemonState.IDLE

    # -- Service -------------------------------------------------------------------------------
    def status(self) -> Status:
        st = self.state
        cur = self._current
        eta, source = self._eta(st)
        devices = self.engine.health() if self.engine is not None else []
        return Status(
            state=st, scan_id=self.scan_id, images_done=self._done, images_total=self._total,
            eta_s=eta, eta_source=source, last_error=self.last_error, devices=devices,
            orientation=cur.k + 1 if cur is not None else None,
            orientations=len(self._recipe.turntable_deg) if self._recipe is not None else 0,
            grid_index=(cur.iv, cur.iu) if cur is not None else None,
            step=cur.index if cur is not None else 0, steps=self._total, message=self._message,
            updated_at=time.time())

    def _eta(self, st: DaemonState) -> tuple[float | None, Any]:
        if self.scan_id is None or st not in (DaemonState.SCANNING, DaemonState.PAUSING,
                                              DaemonState.PAUSED, DaemonState.SUSPENDED,
                                              DaemonState.COMPLETING):
            return None, None
        left = max(0, self._total - self._done)
        times = list(self._commit_times)
        if len(times) >= 4 and times[-1] > times[0]:
            return left * (times[-1] - times[0]) / (len(times) - 1), "measured"
        if self._plan_estimate_s is not None and self._total:
            return self._plan_estimate_s * left / self._total, "plan"
        return None, None

    def list_scans(self) -> list[ScanRecord]:
        assert self.journal is not None
        return self.journal.scans()

    def get_scan(self, scan_id: str) -> ScanRecord:
        assert self.journal is not None
        rec = self.journal.scan(scan_id)
        if rec is None:
            raise NotFound(f"no scan {scan_id!r}")
        return rec

    def events_since(self, last_id: int, timeout_s: float = 0.0) -> list[Event]:
        assert self.events is not None
        return self.events.since(last_id, timeout_s)

    def last_event_id(self) -> int:
        assert self.events is not None
        return self.events.last_id

    def _parse_request(self, req: ScanRequest) -> tuple[Recipe, str | None]:
        given = [x is not None for x in (req.recipe, req.recipe_yaml)]
        if sum(given) > 1 or not (any(given) or req.recipe_path):
            raise RecipeError("give exactly one of recipe, recipe_yaml or recipe_path")
        if req.recipe is not None:
            return validate_recipe(req.recipe, "<request body>"), None
        if req.recipe_yaml is not None:
            src = req.recipe_path or "<request body>"
            base = Path(req.recipe_path).resolve().parent if req.recipe_path else None
            return parse_recipe(req.recipe_yaml, src, base), req.recipe_path
        assert req.recipe_path is not None
        return load_recipe(req.recipe_path), str(Path(req.recipe_path).resolve())

    def _output(self, recipe: Recipe, scan_id: str, out: str | None) -> Path:
        try:
            p = Path(out) if out else Path(recipe.output.format(name=recipe.name, id=scan_id))
        except (KeyError, IndexError, ValueError) as exc:
            raise RecipeError(f"output {recipe.output!r}: only {{name}} and {{id}} may be "
                              f"replaced ({exc})") from exc
        return p if p.is_absolute() else (self.state_dir / "scans" / p).resolve()

    def _lens_meta(self) -> dict[str, Any]:
        lens = lens_for_rig(self.rig_cfg, self.intrinsics_path)
        return {"lensmodel": lens.lensmodel, "intrinsics": [float(v) for v in lens.intrinsics],
                "imagersize": list(lens.imagersize),
                "source": str(self.intrinsics_path or f"{self.rig_path} camera:"),
                "convention": "mrcal; pixel (0, 0) is the centre of the top-left pixel"}

    def start_scan(self, request: ScanRequest) -> ScanRecord:
        assert self.journal is not None
        recipe, recipe_path = self._parse_request(request)
        with self._lock:
            if not self._allowed("start"):
                raise StateConflict(f"cannot start a scan while {self.state.value}")
            try:
                geometry, plan = plan_for(recipe, self.rig_path, self.devices, self.gantry_path,
                                          self.intrinsics_path)
            except DeviceError as exc:  # a soft limit: nothing has moved
                raise RecipeError(str(exc)) from exc
            stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
            scan_id = f"{stamp}-{recipe.name}"
            n = 2
            while self.journal.scan(scan_id) is not None:
                scan_id, n = f"{stamp}-{recipe.name}-{n}", n + 1
            output = self._output(recipe, scan_id, request.out)
            meta = {"geometry": geometry.source, "rig": str(self.rig_path),
                    "time_scale": self.time_scale}
            try:
                if recipe.kind == "calibration":
                    if output.exists() and any(output.iterdir()):
                        raise ValueError("exists and is not empty; refusing to write into it")
                    (output / "raw").mkdir(parents=True, exist_ok=True)
                else:
                    self._create_store(output, plan, scan_id, recipe, geometry)
            except (OSError, ValueError) as exc:
                raise RecipeError(f"output {output}: {exc}") from exc
            self.journal.create_scan(scan_id, recipe.name, recipe.model_dump(mode="json"),
                                     recipe_path, recipe.digest(), str(output), plan.steps, meta)
            self._launch(scan_id)
            return self.get_scan(scan_id)

    def _create_store(self, output: Path, plan: Plan, scan_id: str, recipe: Recipe,
                      geometry: ScanGeometry) -> None:
        LightFieldStore.create(output, list(plan.slabs), {
            "source": "lightslab daemon scan", "scan_id": scan_id, "recipe": recipe.name,
            "units": "mm", "frame": "object (turntable)",
            "turntable_deg": list(recipe.turntable_deg),
            "geometry": geometry.source,
            "gantry": _finite(geometry.gantry.to_yaml_dict()),
            "T_world_ref": geometry.T_world_ref.tolist(),
            "world_frame": "mm; origin at the object centre on the turntable axis, z up "
                           "the axis, y from the home camera towards it",
            "lens": self._lens_meta(),
            "raw": "raw/ holds each capture (PNG, BGR as the camera gave it) and a "
                   "JSON sidecar with the joints read back and T_world_cam"},
            overwrite=False)

    def _launch(self, scan_id: str) -> None:
        assert self.journal is not None
        rec = self.get_scan(scan_id)
        recipe = Recipe.model_validate(rec.recipe)
        self.scan_id, self._recipe = scan_id, recipe
        self._done, self._total = rec.images_done, rec.images_total
        self._commit_times.clear()
        self._current = None
        self._control = Control(shutdown=self._shutdown)
        self.last_error = None
        steps = [s for s, _ in self.journal.steps(scan_id)]
        plan = Plan(tuple(steps), ())
        self._plan_estimate_s = estimate_duration(plan, recipe, self.devices,
                                                  self.time_scale)["total_s"]
        self._send("start", f"scan {scan_id}: {rec.images_done}/{rec.images_total} committed")
        self.journal.set_state(scan_id, DaemonState.SCANNING, started=True)
        self._thread = threading.Thread(target=self._run, args=(scan_id, recipe, rec.output),
                                        name=f"scan-{scan_id}", daemon=True)
        self._thread.start()

    def _run(self, scan_id: str, recipe: Recipe, output: str) -> None:
        assert self.journal is not None
        j = self.journal
        try:
            if self._open_engine(recipe.scene):  # a sim rig shows the recipe's scene
                assert self.engine is not None
                self.engine.home()
            assert self.engine is not None
            geometry = geometry_for(self.rig_path, self.gantry_path)
            lens = lens_for_rig(self.rig_cfg, self.intrinsics_path)
            if recipe.kind == "calibration":
                outcome = self._calibrate(scan_id, recipe, Path(output), geometry, lens)
                self._end(scan_id, outcome, "calibration written to " + output)
                return
            store = LightFieldStore.open(output, "r+")
            runner = ScanRunner(scan_id, recipe, geometry.slab_world(recipe), self.engine, j, store,
                                geometry, lens, self._control, self._fire, self._on_commit,
                                self._on_step)
            try:
                outcome = runner.run()
            finally:  # maps built over every run of the scan (a resume builds its own)
                built = int(store.metadata.get("keystone_maps_built", 0)) + (
                    runner.cache.built if runner.cache is not None else 0)
                store.update_metadata({"keystone_maps_built": built})
            if outcome == "done":
                store.update_metadata({"complete": True})
            self._end(scan_id, outcome, f"scan {scan_id} done")
        except Stopped:
            j.set_state(scan_id, DaemonState.ESTOPPED, "e-stop")
        except DeviceError as exc:
            j.set_state(scan_id, DaemonState.FAULTED, str(exc))
            self._fault(exc)
        except Exception as exc:  # a bug: keep the traceback, fault the daemon
            log.exception("scan %s failed", scan_id)
            j.set_state(scan_id, DaemonState.FAULTED, f"internal error: {exc!r}")
            self._fault(exc)

    def _end(self, scan_id: str, outcome: str, what: str) -> None:
        """Park and record the end of a run of the scan thread."""
        assert self.engine is not None and self.journal is not None
        j = self.journal
        if outcome == "done":
            self._send("complete", "every step committed")
            self.engine.park()
            j.set_state(scan_id, DaemonState.DONE, finished=True)
            self._send("finish", f"{what}; gantry parked")
        elif outcome == "aborted":
            ok, why = self.engine.safe()
            if ok:  # never move into an open door
                self.engine.park()
            j.set_state(scan_id, DaemonState.ABORTED, finished=True)
            self._send("parked", f"scan {scan_id} aborted; " + (
                "gantry parked" if ok else f"gantry NOT parked ({why})"))
        else:
            j.set_state(scan_id, DaemonState.INTERRUPTED)

    def _calibrate(self, scan_id: str, recipe: Recipe, out: Path, geometry: ScanGeometry,
                   guess: LensModel) -> str:
        """A calibration scan: the lens set, the lens fit, the gantry set (planned now with
        the fitted lens unless given, then frozen in the journal), the gantry fit."""
        assert self.engine is not None and self.journal is not None
        c = recipe.calibration
        assert c is not None
        board = cs.board_for(c.board)
        standoff = self.rig_cfg.gantry.standoff_mm
        figures: dict[str, Any] = {}

        def phase(k: int) -> str:
            assert self.engine is not None and self.journal is not None
            runner = ScanRunner(scan_id, recipe, None, self.engine, self.journal, None,
                                geometry, guess, self._control, self._fire, self._on_commit,
                                self._on_step, raw_dir=out / "raw", phase=k)
            verdict = runner.run()
            cs.write_observations(out, k)
            return verdict

        try:
            if c.lens is None:
                if (verdict := phase(0)) != "done":
                    return verdict
                lens, figures["lens"] = cs.fit_lens(out, board, c.lens_model, standoff)
                self._message = f"lens fitted: rms {figures['lens'].get('rms_px', 0):.3f} px"
            else:
                lens = LensModel.from_cameramodel(c.lens)
            steps = [st for st, _ in self.journal.steps(scan_id)]
            if not any(st.k == 1 for st in steps):
                new = cs.steps_from_poses(1, cs.gantry_poses(c, board, lens, standoff),
                                          len(steps))
                check_soft_limits(Plan(tuple(new), ()), self.devices)
                self._total = self.journal.add_steps(scan_id, new)
            if (verdict := phase(1)) != "done":
                return verdict
            _, figures["gantry"] = cs.fit_gantry(out, board, lens)
        except (ValueError, LensError, GantryCalibrationError) as exc:  # the fits' refusals
            raise DeviceError("calibration", "fit_failed", str(exc)) from exc
        cs.write_summary(out, figures)
        return "done"

    def _fault(self, exc: BaseException) -> None:
        self.last_error = str(exc)
        if self.engine is not None:
            try:
                self.engine.estop()  # one device failed: stop the others
            except DeviceError:
                log.warning("stopping the axes after a fault failed", exc_info=True)
        if self.state != DaemonState.ESTOPPED and self._allowed("fault"):
            self._send("fault", f"{exc}; recover with `lightslab reset`, then `lightslab resume`")

    def _fire(self, event: str, cause: str) -> None:
        # Check and send under the lock: pause() sets the runner's flag and then sends
        # "pause" under it; checking outside could see "scanning" in between, drop the
        # boundary's paused_at_boundary and leave the daemon in "pausing" for good.
        with self._lock:
            if self._allowed(event):
                self._send(event, cause)

    def _on_step(self, step: Step) -> None:
        self._current = step

    def _on_commit(self, step: Step, done: int, tm: StepTimes) -> None:
        # Two reprojection workers commit concurrently: the one that counted first may
        # report last, so keep the larger count (images_done never goes backwards). Its
        # own lock: the service lock may be held by a caller waiting on this scan thread.
        with self._done_lock:
            self._done = max(self._done, done)
        self._commit_times.append(time.monotonic())
        self.timings.append(tm)
        if self.events is not None:
            self.events.append("progress", self.status().model_dump(mode="json"))

    # -- control ---------------------------------------------------------------------------------
    def pause(self) -> Status:
        with self._lock:
            if not self._allowed("pause"):
                raise StateConflict(f"nothing to pause while {self.state.value}")
            self._control.pause.set()
            self._send("pause", "operator: pause (takes effect at the next step boundary)")
        return self.status()

    def resume(self, scan_id: str | None = None) -> Status:
        assert self.journal is not None
        with self._lock:
            st = self.state
            if st == DaemonState.PAUSED and (scan_id is None or scan_id == self.scan_id):
                self._control.pause.clear()  # here, not in the runner (see _boundary)
                self._control.resume.set()
                self._send("resume", "operator: resume")
                return self.status()
            if not self._allowed("start"):
                raise StateConflict(f"cannot resume while {st.value}"
                                    + ("; run `lightslab reset` first" if st in (
                                        DaemonState.FAULTED, DaemonState.ESTOPPED) else ""))
            if scan_id is None:
                candidates = [s for s in self.journal.scans() if s.state in RESUMABLE]
                if not candidates:
                    raise StateConflict("no interrupted scan to resume")
                scan_id = candidates[-1].id
            rec = self.get_scan(scan_id)
            if rec.state not in RESUMABLE:
                raise StateConflict(f"scan {scan_id} is {rec.state.value}; nothing to resume")
            self._launch(scan_id)
        return self.status()

    def abort(self) -> Status:
        with self._lock:
            if not self._allowed("abort"):
                raise StateConflict(f"nothing to abort while {self.state.value}")
            self._control.abort.set()
            self._send("abort", "operator: abort")
        return self.status()

    def estop(self) -> Status:
        with self._lock:
            if self.state == DaemonState.ESTOPPED:
                return self.status()
            self._send("estop", "operator: e-stop (every axis stopped; `lightslab reset` to recover)")
        if self.engine is not None:
            try:
                self.engine.estop()
            except DeviceError as exc:
                self.last_error = str(exc)
        return self.status()

    def reset(self) -> Status:
        with self._lock:
            if not self._allowed("reset"):
                raise StateConflict(f"nothing to reset while {self.state.value}")
            t = self._thread
        if t is not None:
            t.join(timeout=30.0)
        assert self.engine is not None and self.journal is not None
        self._send("reset", "operator: reset")
        try:
            self.engine.reset()
            self.engine.home()
        except DeviceError as exc:
            self._fault(exc)
            return self.status()
        self._send("homed", "all joints homed after reset")
        self.last_error = None
        if any(s.state in RESUMABLE for s in self.journal.scans()):
            for s in self.journal.unfinished():
                self.journal.set_state(s.id, DaemonState.INTERRUPTED)
            self._send("found_interrupted", "the interrupted scan waits for `lightslab resume`")
        return self.status()

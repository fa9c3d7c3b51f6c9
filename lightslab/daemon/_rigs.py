"""Where the drivers and the simulation meet: a rig file's ``twin:NAME`` ports get the
simulation's wire-protocol twins (:func:`start_twins`), so the real drivers run against
simulated devices (:func:`open_rig_with_twins`). ``lightslab rig check``, the daemon, the
tests and the benchmarks use these helpers.

Units: each joint's (mm for ``x``/``y``, rad for the rotary joints, as the rig file's
properties give them), seconds; ``time_scale`` speeds up the twins' simulated time.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from lightslab.lightfield import RigFileError

DEFAULT_SIM_RIG = Path(__file__).resolve().parents[2] / "configs" / "rigs" / "sim.yaml"
TWIN_KINDS = ("dynamixel", "modbus", "grbl")


# -- twins from a rig file -----------------------------------------------------------------
@dataclass
class TwinSet:
    """Running twins: ``ports`` maps each ``twin:NAME`` placeholder to the real path or
    ``tcp://`` address; ``camera`` is the sim camera twin (a VideoCapture look-alike)."""

    plant: Any
    ports: dict[str, str] = field(default_factory=dict)
    twins: dict[str, Any] = field(default_factory=dict)
    camera: Any = None
    sim_rig: Any = None

    def close(self) -> None:
        for twin in self.twins.values():
            twin.close()
        if self.camera is not None:
            self.camera.release()
        if self.sim_rig is not None:
            try:
                self.sim_rig.close()
            except Exception:
                # MuJoCo's EGL contexts can only be released by the thread that rendered
                # with them (the daemon's scan thread); the process frees them at exit.
                logging.getLogger("lightslab.daemon").debug("sim renderer close", exc_info=True)

    def __enter__(self) -> TwinSet:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def make_plant(devices: Any, time_scale: float = 1.0, scene: str | Path | None = None,
               rig_file: str | Path | None = None) -> tuple[Any, Any]:
    """A MotionPlant for the rig: over the MuJoCo ``SimRig`` when ``scene`` is given, else
    the kinematic plant with each joint's travel, velocity and acceleration from the rig
    file. Returns (plant, sim_rig or None)."""
    from lightslab.simulation import twins as tw

    defaults = {s.name: s for s in tw.default_joint_specs()}
    if scene is not None:
        from lightslab.simulation import SimRig

        rig = SimRig(scene, rig_file)
        specs = {s.name: s for s in tw.joint_specs_from_rig(rig)}
        for name, j in devices.joints.items():  # the rig file's profile, the sim's travel
            s = specs[name]
            specs[name] = tw.JointSpec(name, s.travel, j.velocity or s.v_max,
                                       j.acceleration or s.a_max)
        return tw.MotionPlant(list(specs.values()), tw.SimRigPlant(rig),
                              time_scale=time_scale), rig
    specs = []
    for name, j in devices.joints.items():
        d = defaults[name]
        travel = tuple(j.travel) if j.travel is not None else d.travel
        specs.append(tw.JointSpec(name, travel, j.velocity or d.v_max, j.acceleration or d.a_max))
    return tw.MotionPlant(specs, time_scale=time_scale), None


def start_twins(
    devices: Any, plant: Any, kinds: tuple[str, ...] = (*TWIN_KINDS, "camera"),
    modbus_transport: str = "tcp", tcp: tuple[str, int] | None = None, sim_rig: Any = None,
    skip_ports: set[str] | frozenset[str] = frozenset(),
) -> TwinSet:
    """Start a twin for every ``twin:NAME`` port of the rig whose backend is in ``kinds``
    (except ``skip_ports``, served elsewhere)."""
    from lightslab.simulation import twins as tw

    out = TwinSet(plant, sim_rig=sim_rig)
    c = devices.config
    by_port: dict[str, list[tuple[str, Any]]] = {}
    for name, j in c.joints.items():
        if j.port.startswith("twin:") and j.backend in kinds and j.port not in skip_ports:
            by_port.setdefault(j.port, []).append((name, j))
    try:
        for port, joints in by_port.items():
            backend = joints[0][1].backend
            if backend == "dynamixel":
                servos = [tw.DynamixelServo(int(j.id), name, round(j.zero), j.direction, j.scale)
                          for name, j in joints]
                twin: Any = tw.DynamixelTwin(plant, servos)
            elif backend == "grbl":
                axes = [tw.GrblAxisMap(j.axis, name, j.scale,
                                       (j.velocity * j.scale * 60.0) if j.velocity else 12000.0)
                        for name, j in joints]
                twin = tw.GrblTwin(plant, axes)
            else:
                drives = []
                for name, j in joints:
                    regs = {k: v for k, v in (j.registers or {}).items()}
                    cmds = j.commands or {}
                    if any(cmds.get(k, v) != v for k, v in
                           (("move", 1), ("home", 2), ("reset", 4), ("stop", 8))):
                        raise RigFileError(f"{devices.path}: joint {name}: the Modbus twin "
                                         "implements command codes move=1 home=2 reset=4 "
                                         "stop=8 only")
                    drives.append(tw.ModbusDrive(int(j.id), name, j.scale * j.direction,
                                                 round(j.zero), tw.DriveRegisters(**regs),
                                                 tw.StatusBits(**(j.status_bits or {}))))
                units = {s.id for s in (*c.lights.values(), *c.interlocks.values())
                         if s.port == port}
                host, tcp_port = tcp if tcp is not None else ("127.0.0.1", 0)
                twin = tw.ModbusTwin(plant, drives, [tw.ModbusIO(u) for u in sorted(units)],
                                     modbus_transport, host, tcp_port)
            out.twins[port] = twin
            out.ports[port] = twin.path
        if "modbus" in kinds:  # I/O units on a port with no drive
            for s in (*c.lights.values(), *c.interlocks.values()):
                if s.port.startswith("twin:") and s.port not in out.twins \
                        and s.port not in skip_ports:
                    units = sorted({x.id for x in (*c.lights.values(), *c.interlocks.values())
                                    if x.port == s.port})
                    host, tcp_port = tcp if tcp is not None else ("127.0.0.1", 0)
                    twin = tw.ModbusTwin(plant, [], [tw.ModbusIO(u) for u in units],
                                         modbus_transport, host, tcp_port)
                    out.twins[s.port] = twin
                    out.ports[s.port] = twin.path
        cam = c.camera
        if cam is not None and "camera" in kinds and str(cam.port).startswith("twin:") \
                and str(cam.port) not in skip_ports:
            w, h = (cam.width or 256), (cam.height or 256)
            render = None
            if sim_rig is not None:
                w, h = sim_rig.rig.camera.width, sim_rig.rig.camera.height
                render = tw.sim_rig_renderer(sim_rig, plant.lock)
            out.camera = tw.SimCameraTwin(plant, render, w, h, cam.fps, cam.buffers)
    except BaseException:
        out.close()
        raise
    return out


def open_rig_with_twins(rig_path: str | Path, time_scale: float = 1.0,
                        scene: str | Path | None = None, modbus_transport: str = "tcp",
                        ports: dict[str, str] | None = None,
                        lenient: bool = False) -> tuple[Any, TwinSet]:
    """Load a rig file, start twins for its ``twin:`` ports, open the drivers on them."""
    from lightslab.drivers import Rig, load_rig_devices

    devices = load_rig_devices(rig_path)
    plant, sim_rig = make_plant(devices, time_scale, scene, rig_path if scene else None)
    overrides = dict(ports or {})
    twins = start_twins(devices, plant, modbus_transport=modbus_transport, sim_rig=sim_rig,
                        skip_ports=set(overrides))
    try:
        rig = Rig(devices, {**twins.ports, **overrides}, camera_source=twins.camera,
                  camera_time_base=twins.camera.now if twins.camera is not None else None,
                  lenient=lenient)
    except BaseException:
        twins.close()
        raise
    return rig, twins

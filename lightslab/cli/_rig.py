"""``lightslab rig check RIG`` and ``lightslab sim twin dynamixel|modbus|grbl``.

This module is where the two independent layers meet: it reads a rig file with the
drivers' schema and starts the simulation's twins for every ``twin:NAME`` port
(:func:`start_twins`), so ``rig check configs/rigs/sim.yaml`` exercises the real drivers
against the twins. Tests use the same helpers.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import select
import signal
import socket
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

import typer

from ._errors import user_errors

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
            self.sim_rig.close()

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
                        raise ValueError(f"{devices.path}: joint {name}: the Modbus twin "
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


# -- commands --------------------------------------------------------------------------------
def _parse_ports(values: list[str] | None) -> dict[str, str]:
    out: dict[str, str] = {}
    for item in values or []:
        key, sep, value = item.partition("=")
        if not sep or not key or not value:
            raise ValueError(f"--port wants NAME=PATH (e.g. twin:grbl=/dev/pts/4), got {item!r}")
        out[key] = value
    return out


def _fmt_pos(value: float | None, unit: str) -> str:
    if value is None:
        return "-"
    return f"{value * 1000:.3f} mm" if unit == "m" else f"{math.degrees(value):.3f} deg"


def rig_check(
    rig: Annotated[Path, typer.Argument(help="Rig file (configs/rigs/*.yaml).")],
    port: Annotated[list[str] | None, typer.Option(
        "--port", help="Substitute a port: NAME=PATH, e.g. twin:grbl=/dev/pts/4.")] = None,
    json_out: Annotated[Path | None, typer.Option("--json", help="Also write the report.")
                        ] = None,
    time_scale: Annotated[float, typer.Option(help="Twins' simulated-time speed-up.")] = 1.0,
    scene: Annotated[Path | None, typer.Option(
        "--scene", help="Twins move the MuJoCo rig of this scene (else a kinematic plant); "
        "the camera twin renders it.")] = None,
) -> None:
    """Connect to every device of RIG and report identity, position, faults and
    round-trip latency. Never moves anything. ``twin:NAME`` ports start the simulated
    devices in-process (unless --port points them elsewhere)."""
    from rich.console import Console
    from rich.table import Table

    from lightslab.drivers import DeviceError

    with user_errors():
        overrides = _parse_ports(port)
        try:
            rig_obj, twins = open_rig_with_twins(rig, time_scale, scene, ports=overrides,
                                                 lenient=True)
        except DeviceError as exc:
            raise OSError(f"{rig}: {exc}") from exc
        try:
            reports = rig_obj.check()
        finally:
            rig_obj.close()
            twins.close()
        table = Table(title=f"rig check {rig}")
        for col in ("device", "backend", "port", "model", "firmware", "position", "faults",
                    "latency"):
            table.add_column(col)
        for r in reports:
            pos = _fmt_pos(r.position, r.unit) if r.unit else ", ".join(
                f"{k}={v}" for k, v in r.extra.items())
            faults = r.error or (", ".join(r.faults) if r.faults else "none")
            if r.unit and "state" in r.extra:
                faults += f" ({r.extra['state']})"
            style = "red" if not r.ok else ""
            table.add_row(r.name, r.backend, r.port, r.model, r.firmware, pos, faults,
                          f"{r.latency_ms:.2f} ms" if r.latency_ms is not None else "-",
                          style=style)
        Console().print(table)
        if json_out is not None:
            json_out.write_text(json.dumps([{**r.__dict__, "faults": list(r.faults)}
                                            for r in reports], indent=2, default=str))
        if not all(r.ok for r in reports):
            raise typer.Exit(1)


def _tcp_bridge(path: str, host: str, port: int, stop: threading.Event) -> socket.socket:
    """Serve a pty twin over TCP (one client at a time): bytes are pumped between the
    client socket and the twin's serial port."""
    server = socket.create_server((host, port))
    server.settimeout(0.1)

    def serve_clients(fd: int) -> None:
        while not stop.is_set():
            try:
                conn, _ = server.accept()
            except TimeoutError:
                continue
            with conn:
                while not stop.is_set():
                    ready, _, _ = select.select([conn, fd], [], [], 0.1)
                    if conn in ready:
                        data = conn.recv(4096)
                        if not data:
                            break
                        os.write(fd, data)
                    if fd in ready:
                        conn.sendall(os.read(fd, 4096))

    def pump() -> None:
        fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
        try:
            serve_clients(fd)
        except (OSError, ValueError):  # the server or the twin closed under us: shutting down
            pass
        finally:
            os.close(fd)

    threading.Thread(target=pump, name="twin-tcp-bridge", daemon=True).start()
    return server


def serve_twin(kind: str, rig: Path | None, tcp: str | None, rtu: bool, time_scale: float,
               stop: threading.Event, announce: Callable[[str], None],
               scene: Path | None = None) -> None:
    """Start one twin, ``announce`` its pty path or address, serve until ``stop`` is set."""
    from lightslab.drivers import load_rig_devices
    from lightslab.simulation import twins as tw

    if kind not in TWIN_KINDS:
        raise ValueError(f"twin kind must be one of {', '.join(TWIN_KINDS)}, got {kind!r}")
    address: tuple[str, int] | None = None
    if tcp is not None:
        host, _, p = tcp.rpartition(":")
        if not host or not p.isdigit():
            raise ValueError(f"--tcp wants HOST:PORT, got {tcp!r}")
        address = (host, int(p))
    devices = load_rig_devices(rig or DEFAULT_SIM_RIG)
    plant, sim_rig = make_plant(devices, time_scale, scene, rig if scene else None)
    if rig is None and kind != "modbus":
        twin: Any = tw.DynamixelTwin(plant) if kind == "dynamixel" else tw.GrblTwin(plant)
        twins = TwinSet(plant, {f"twin:{kind}": twin.path}, {f"twin:{kind}": twin})
    else:
        twins = start_twins(devices, plant, (kind,), "rtu" if rtu else "tcp",
                            address if kind == "modbus" else None)
    twins.sim_rig = sim_rig
    server = None
    try:
        if not twins.twins:
            raise ValueError(f"{rig}: no twin: port uses backend {kind!r}")
        twin = next(iter(twins.twins.values()))
        if address is not None and kind != "modbus":
            server = _tcp_bridge(twin.path, address[0], address[1], stop)
            announce(f"tcp://{address[0]}:{server.getsockname()[1]}")
        else:
            announce(twin.path)
        while not stop.wait(0.2):
            pass
    finally:
        stop.set()
        if server is not None:
            server.close()
        twins.close()


def sim_twin(
    kind: Annotated[str, typer.Argument(help="dynamixel, modbus or grbl.")],
    rig: Annotated[Path | None, typer.Option(
        "--rig", help="Rig file whose twin: devices to serve (default: the built-in map, "
        "which is configs/rigs/sim.yaml's).")] = None,
    tcp: Annotated[str | None, typer.Option(
        "--tcp", help="Serve on HOST:PORT over TCP (Modbus TCP; a raw byte stream for "
        "dynamixel/grbl).")] = None,
    rtu: Annotated[bool, typer.Option("--rtu", help="Modbus: RTU on a pty, not TCP.")] = False,
    time_scale: Annotated[float, typer.Option(help="Simulated-time speed-up.")] = 1.0,
    scene: Annotated[Path | None, typer.Option(
        "--scene", help="Move the MuJoCo rig of this scene (else a kinematic plant).")] = None,
) -> None:
    """Start one twin alone. Prints its pty path or address on the first line of stdout,
    then serves until interrupted (Ctrl-C or SIGTERM)."""
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    with user_errors(), contextlib.suppress(KeyboardInterrupt):
        serve_twin(kind, rig, tcp, rtu, time_scale, stop, lambda s: print(s, flush=True))


def register(app: typer.Typer) -> None:
    rig_app = typer.Typer(name="rig", help="The rig's devices (rig file devices: section).",
                          no_args_is_help=True)
    rig_app.command("check")(rig_check)
    app.add_typer(rig_app, name="rig")
    from ._sim import sim_app  # the simulation's `sim` group gets the `twin` command

    sim_app.command("twin")(sim_twin)

"""``lightslab rig check RIG`` and ``lightslab sim twin dynamixel|modbus|grbl``.

The twins for a rig file's ``twin:NAME`` ports come from :mod:`lightslab.daemon`
(``start_twins``), so ``rig check configs/rigs/sim.yaml`` exercises the real drivers
against the twins.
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
from pathlib import Path
from typing import Annotated, Any

import typer

from lightslab.daemon import (
    DEFAULT_SIM_RIG,
    TWIN_KINDS,
    TwinSet,
    make_plant,
    open_rig_with_twins,
    start_twins,
)

from ._errors import user_errors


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

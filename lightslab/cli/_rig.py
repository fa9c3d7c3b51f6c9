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
from ._usage import CliUsageError, check_input, check_output, graceful_interrupt, staged_output


# -- commands --------------------------------------------------------------------------------
def _parse_ports(values: list[str] | None) -> dict[str, str]:
    out: dict[str, str] = {}
    for item in values or []:
        key, sep, value = item.partition("=")
        if not sep or not key or not value:
            raise CliUsageError(
                f"--port wants NAME=PATH (e.g. twin:grbl=/dev/pts/4), got {item!r}")
        out[key] = value
    return out


def _fmt_pos(value: float | None, unit: str) -> str:
    if value is None:
        return "-"
    return f"{value:.3f} mm" if unit == "mm" else f"{math.degrees(value):.3f} deg"


def rig_check(
    rig: Annotated[Path, typer.Argument(metavar="RIG", help="Rig file (configs/rigs/*.yaml).")],
    port: Annotated[list[str] | None, typer.Option(
        "--port", metavar="NAME=PATH",
        help="Substitute a port (repeatable), e.g. twin:grbl=/dev/pts/4.")] = None,
    json_out: Annotated[Path | None, typer.Option(
        "--json", metavar="PATH", help="Also write the report as JSON.")] = None,
    time_scale: Annotated[float, typer.Option(help="Twins' simulated-time speed-up.")] = 1.0,
    scene: Annotated[Path | None, typer.Option(
        "--scene", help="Twins move the MuJoCo rig of this scene (else a kinematic plant); "
        "the camera twin renders it.")] = None,
) -> None:
    """Connect to every device of RIG and report identity, position, faults and
    round-trip latency. Never moves anything.

    ``twin:NAME`` ports start the simulated devices in-process (unless --port points them
    elsewhere). Exits 1 when a device is not healthy.

    Example:
    lightslab rig check configs/rigs/sim.yaml --json rig_report.json
    """
    from rich.console import Console
    from rich.table import Table

    from lightslab.drivers import DeviceError

    with user_errors():
        overrides = _parse_ports(port)
        if not time_scale > 0:
            raise CliUsageError(f"--time-scale must be > 0, got {time_scale:g}")
        check_input(rig, "rig file")
        if scene is not None:
            check_input(scene, "scene file", "--scene")
        if json_out is not None:
            check_output(json_out, "--json", suffixes=(".json",))
        try:
            rig_obj, twins = open_rig_with_twins(rig, time_scale, scene, ports=overrides,
                                                 lenient=True)
        except DeviceError as exc:
            raise CliUsageError(f"{rig}: {exc}") from exc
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
            with staged_output(json_out) as tmp:
                tmp.write_text(json.dumps([{**r.__dict__, "faults": list(r.faults)}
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


def parse_tcp(tcp: str) -> tuple[str, int]:
    """``HOST:PORT`` with PORT in 0..65535 (0: any free port)."""
    host, _, p = tcp.rpartition(":")
    if not host or not p.isdigit():
        raise CliUsageError(f"--tcp wants HOST:PORT, got {tcp!r}")
    if not 0 <= int(p) <= 65535:
        raise CliUsageError(f"--tcp {tcp}: the port must lie in 0..65535")
    return host.strip("[]"), int(p)


def probe_listen(host: str, port: int) -> None:
    """Refuse an address that cannot be listened on (in use, not local, bad name)."""
    try:
        socket.create_server((host, port)).close()
    except OSError as exc:
        why = os.strerror(exc.errno).lower() if exc.errno else str(exc)
        raise CliUsageError(f"--tcp {host}:{port}: cannot listen there ({why})") from None


def serve_twin(kind: str, rig: Path | None, tcp: str | None, rtu: bool, time_scale: float,
               stop: threading.Event, announce: Callable[[str], None],
               scene: Path | None = None) -> None:
    """Start one twin, ``announce`` its pty path or address, serve until ``stop`` is set."""
    from lightslab.drivers import load_rig_devices
    from lightslab.simulation import twins as tw

    if kind not in TWIN_KINDS:
        raise CliUsageError(f"twin kind must be one of {', '.join(TWIN_KINDS)}, got {kind!r}")
    if not time_scale > 0:
        raise CliUsageError(f"--time-scale must be > 0, got {time_scale:g}")
    if rig is not None:
        check_input(rig, "rig file", "--rig")
    if scene is not None:
        check_input(scene, "scene file", "--scene")
    address: tuple[str, int] | None = None
    if tcp is not None:
        address = parse_tcp(tcp)
        probe_listen(*address)  # the same words for every twin, before any twin starts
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
            raise CliUsageError(f"{rig}: no twin: port uses backend {kind!r}")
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
    kind: Annotated[str, typer.Argument(metavar="KIND", help="dynamixel, modbus or grbl.")],
    rig: Annotated[Path | None, typer.Option(
        "--rig", help="Rig file whose twin: devices to serve (default: the built-in map, "
        "which is configs/rigs/sim.yaml's).")] = None,
    tcp: Annotated[str | None, typer.Option(
        "--tcp", metavar="HOST:PORT", help="Serve on HOST:PORT over TCP (Modbus TCP; a raw "
        "byte stream for dynamixel and grbl).")] = None,
    rtu: Annotated[bool, typer.Option("--rtu", help="Modbus: RTU on a pty, not TCP.")] = False,
    time_scale: Annotated[float, typer.Option(help="Simulated-time speed-up.")] = 1.0,
    scene: Annotated[Path | None, typer.Option(
        "--scene", help="Move the MuJoCo rig of this scene (else a kinematic plant).")] = None,
) -> None:
    """Start one twin alone. Prints its pty path or address on the first line of stdout,
    then serves until interrupted (Ctrl-C or SIGTERM).

    Example:
    lightslab sim twin grbl --tcp 127.0.0.1:5020 --time-scale 10
    """
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    with user_errors(), graceful_interrupt(), contextlib.suppress(KeyboardInterrupt):
        serve_twin(kind, rig, tcp, rtu, time_scale, stop, lambda s: print(s, flush=True), scene)


rig_app = typer.Typer(name="rig", no_args_is_help=True, help="""The rig's devices (the rig
file's devices: section).

Example:
lightslab rig check configs/rigs/sim.yaml
""")
rig_app.command("check")(rig_check)


def register(app: typer.Typer) -> None:
    """The ``rig`` group; ``sim twin`` (defined here) is added by ``_sim``'s group."""
    app.add_typer(rig_app, name="rig")

"""Rig files (``devices:``), ``lightslab rig check`` and ``lightslab sim twin`` against
the twins."""

from __future__ import annotations

import contextlib
import json
import math
import queue
import socket
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest
from typer.testing import CliRunner

from lightslab.cli import app
from lightslab.cli._rig import serve_twin
from lightslab.drivers import (
    DynamixelAxis,
    DynamixelBus,
    ModbusAxis,
    ModbusBus,
    ModbusLight,
    RigFileError,
    joint_unit,
    load_rig_devices,
)
from lightslab.simulation.twins import free_tcp_port

REPO = Path(__file__).resolve().parents[1]
SIM_RIG = REPO / "configs" / "rigs" / "sim.yaml"
LAB_RIG = REPO / "configs" / "rigs" / "example-lab.yaml"

GOOD = """\
devices:
  joints:
    x: {backend: grbl, port: /dev/ttyACM0, axis: X, scale_per_mm: 1, limits_mm: [-400, 400],
        travel_mm: [-500, 500]}
    y: {backend: grbl, port: /dev/ttyACM0, axis: Y, scale_per_mm: 1, limits_mm: [-200, 200]}
    pan: {backend: dynamixel, port: /dev/ttyUSB0, id: 1, zero_counts: 2048, scale_per_rad: 651.9,
          limits_rad: [-1.2, 1.2]}
    tilt: {backend: dynamixel, port: /dev/ttyUSB0, id: 2, zero_counts: 2048, scale_per_deg: 11.4,
           limits_deg: [-50, 50], velocity_deg_s: 90}
    turntable:
      backend: modbus
      port: tcp://10.0.0.5:502
      id: 1
      scale_per_rad: 5729.58
      limits_rad: [-6.0, 6.0]
      travel_rad: [-7.0, 7.0]
      registers: {target: 0, command: 2, status: 3, actual: 4}
"""


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "rig.yaml"
    p.write_text(text)
    return p


def _line_of(text: str, needle: str, occurrence: int = 1) -> int:
    lines = [i + 1 for i, line in enumerate(text.splitlines()) if needle in line]
    return lines[occurrence - 1]


def test_shipped_rigs_load() -> None:
    sim = load_rig_devices(SIM_RIG)
    assert set(sim.joints) == {"x", "y", "pan", "tilt", "turntable"}
    assert {j.backend for j in sim.joints.values()} == {"grbl", "dynamixel", "modbus"}
    lab = load_rig_devices(LAB_RIG)
    assert lab.config.camera is not None and lab.config.lights


def test_good_rig_loads(tmp_path: Path) -> None:
    rig = load_rig_devices(_write(tmp_path, GOOD))
    assert rig.joints["turntable"].registers == {"target": 0, "command": 2, "status": 3,
                                                 "actual": 4}
    # Each joint in its unit: x and y in mm, degrees converted to rad.
    x, tilt = rig.joints["x"], rig.joints["tilt"]
    assert x.limits == (-400.0, 400.0) and x.travel == (-500.0, 500.0) and x.scale == 1.0
    assert tilt.limits == pytest.approx((-math.radians(50), math.radians(50)))
    assert tilt.velocity == pytest.approx(math.radians(90))
    assert tilt.scale == pytest.approx(11.4 * 180 / math.pi) and tilt.zero == 2048
    assert [joint_unit(n) for n in ("x", "y", "pan", "tilt", "turntable")] == \
        ["mm", "mm", "rad", "rad", "rad"]


@pytest.mark.parametrize(("edit", "needle", "message"), [
    # the keys from before units were named: each at its key, with the new name
    (("scale_per_mm: 1, limits_mm: [-400, 400]", "scale_per_mm: 1, limits: [-0.4, 0.4]"),
     "    x:", "old key (keys name their unit now): did you mean limits_mm for limits (x and "
     "y in mm now, not m)?"),
    (("zero_counts: 2048, scale_per_rad", "zero: 2048, scale_per_rad"), "    pan:",
     "old key (keys name their unit now): did you mean zero_counts for zero?"),
    (("scale_per_rad: 5729.58", "scale: 5729.58"), "scale: 5729.58",
     "did you mean scale_per_rad or scale_per_deg for scale?"),
    # a key in another kind's unit
    (("limits_rad: [-6.0, 6.0]", "limits_mm: [-6.0, 6.0]"), "limits_mm: [-6.0, 6.0]",
     "joint turntable is rotary (rad or deg): did you mean 'limits_rad' or 'limits_deg'?"),
    (("travel_mm: [-500, 500]", "travel_deg: [-500, 500]"), "travel_deg",
     "joint x is linear (mm): did you mean 'travel_mm'?"),
    # one unit per quantity; limits and scale required
    (("limits_deg: [-50, 50]", "limits_deg: [-50, 50], limits_rad: [-0.8, 0.8]"), "limits_rad: [-0.8",
     "give one of limits_rad and limits_deg"),
    (("scale_per_mm: 1, limits_mm: [-200, 200]", "limits_mm: [-200, 200]"), "    y:",
     "needs scale_per_mm"),
])
def test_unit_keys_name_file_line_and_replacement(tmp_path: Path, edit: tuple[str, str],
                                                  needle: str, message: str) -> None:
    text = GOOD.replace(*edit)
    assert text != GOOD
    path = _write(tmp_path, text)
    with pytest.raises(RigFileError) as err:
        load_rig_devices(path)
    msg = str(err.value)
    assert msg.startswith(f"{path}:{_line_of(text, needle)}:"), msg
    assert message in msg, msg


@pytest.mark.parametrize(("edit", "needle", "message"), [
    (("backend: dynamixel, port: /dev/ttyUSB0, id: 2",
      "backend: herkulex, port: /dev/ttyUSB0, id: 2"), "tilt:", "got 'herkulex'"),
    (("port: /dev/ttyUSB0, id: 2", "port: /dev/ttyUSB0, id: 1"), "tilt:", "overlaps joint pan"),
    (("axis: Y", "axis: X"), "    y:", "overlaps joint x"),
    (("{target: 0, command: 2, status: 3, actual: 4}", "{target: 0, command: 2, status: 3}"),
     "registers:", "missing register(s) actual"),
    (("{target: 0, command: 2, status: 3, actual: 4}", "{target: 0, command: 1, status: 3, "
      "actual: 4}"), "registers:", "overlaps target"),
    (("limits_rad: [-6.0, 6.0]", "limits_rad: [-6.0, 7.5]"), "limits_rad: [-6.0, 7.5]",
     "outside the travel"),
    (("limits_rad: [-1.2, 1.2]", "limits_rad: [-1.2, 3.5]"), "limits_rad: [-1.2, 3.5]",
     "outside the travel"),
    (("limits_mm: [-400, 400]", "limits_mm: [-400, 600]"), "    x:",
     "limits [-400.0, 600.0] mm are outside the travel [-500.0, 500.0] mm"),
])
def test_bad_rig_files_name_file_and_line(tmp_path: Path, edit: tuple[str, str], needle: str,
                                          message: str) -> None:
    text = GOOD.replace(*edit)
    assert text != GOOD
    path = _write(tmp_path, text)
    with pytest.raises(RigFileError) as err:
        load_rig_devices(path)
    msg = str(err.value)
    assert msg.startswith(f"{path}:{_line_of(text, needle)}:"), msg
    assert message in msg


def test_unmapped_joint_and_missing_section(tmp_path: Path) -> None:
    text = "\n".join(line for line in GOOD.splitlines()[:-8])  # drop turntable
    with pytest.raises(RigFileError, match="turntable not mapped"):
        load_rig_devices(_write(tmp_path, text))
    with pytest.raises(RigFileError, match=r"rig.yaml:1:1: devices: no top-level 'devices:'"):
        load_rig_devices(_write(tmp_path, "gantry: {}\n"))


def test_rig_check_against_twins_never_moves(tmp_path: Path) -> None:
    out = tmp_path / "check.json"
    result = CliRunner().invoke(app, ["rig", "check", str(SIM_RIG), "--time-scale", "20",
                                      "--json", str(out)])
    # the table truncates long faults: name each unhealthy device's report in full
    unhealthy = ([r for r in json.loads(out.read_text()) if r["error"] or r["faults"]]
                 if out.exists() else [])
    assert result.exit_code == 0, f"{result.output}\nunhealthy: {unhealthy}"
    reports = {r["name"]: r for r in json.loads(out.read_text())}
    assert set(reports) == {"x", "y", "pan", "tilt", "turntable", "key", "door", "camera"}
    assert reports["pan"]["model"] == "1020" and reports["pan"]["firmware"] == "48"
    assert reports["x"]["firmware"].startswith("1.1h")
    assert reports["turntable"]["model"] == "0x5a01"
    for name in ("x", "y", "pan", "tilt", "turntable"):
        assert reports[name]["position"] == 0.0 and reports[name]["latency_ms"] > 0
        assert not reports[name]["error"]
    assert "locked" in reports["x"]["extra"]["state"]  # GRBL waits for $H; not moved


def test_rig_check_reports_an_unreachable_device(tmp_path: Path) -> None:
    out = tmp_path / "check.json"
    result = CliRunner().invoke(app, ["rig", "check", str(SIM_RIG), "--time-scale", "20",
                                      "--port", "twin:grbl=/dev/does-not-exist",
                                      "--json", str(out)])
    assert result.exit_code == 1  # reported, and every other device still checked
    reports = {r["name"]: r for r in json.loads(out.read_text())}
    assert "open_failed" in reports["x"]["error"] and "open_failed" in reports["y"]["error"]
    assert reports["pan"]["model"] == "1020" and not reports["pan"]["error"]


def test_sim_twin_cli_serves_a_real_client() -> None:
    """The twin alone from the CLI in its own process: the first stdout line is its pty
    path; a real driver talks to it; SIGTERM ends it."""
    proc = subprocess.Popen([sys.executable, "-c", "from lightslab.cli import main; main()",
                             "sim", "twin", "dynamixel", "--time-scale", "20"],
                            stdout=subprocess.PIPE, text=True, cwd=REPO)
    try:
        assert proc.stdout is not None
        path = proc.stdout.readline().strip()
        assert path.startswith("/dev/pts/")
        bus = DynamixelBus(path)
        try:
            axis = DynamixelAxis(bus, 2, "tilt", (-1.0, 1.0))
            assert axis.info().model == "1020"
            axis.move_to(0.3)
            axis.wait_settled(5.0)
            assert axis.position() == pytest.approx(0.3, abs=3e-3)
        finally:
            bus.close()
    finally:
        proc.terminate()
        assert proc.wait(10) == 0


@contextlib.contextmanager
def _serving(*args: object) -> Iterator[str]:
    """``sim twin``'s body (``serve_twin``) in a thread; yields the announced address."""
    stop = threading.Event()
    lines: queue.Queue[str] = queue.Queue()
    th = threading.Thread(target=serve_twin, args=(*args, 20.0, stop, lines.put), daemon=True)
    th.start()
    try:
        yield lines.get(timeout=10.0)
    finally:
        stop.set()
        th.join(5.0)
        assert not th.is_alive()


def test_sim_twin_modbus_tcp_serves_the_default_map() -> None:
    with _serving("modbus", None, f"127.0.0.1:{free_tcp_port()}", False) as address:
        assert address.startswith("tcp://127.0.0.1:")
        mb = ModbusBus(address)
        try:  # the default register map is sim.yaml's: the turntable drive at unit 3
            axis = ModbusAxis(mb, 3, "turntable", (-6.9, 6.9), 36000 / (2 * math.pi))
            assert axis.info().model == "0x5a01"
            axis.move_to(0.5)
            axis.wait_settled(5.0)
            assert axis.position() == pytest.approx(0.5, abs=2e-3)
        finally:
            mb.close()


def test_sim_twin_grbl_over_tcp_and_rtu_modbus_from_the_rig() -> None:
    with _serving("grbl", None, "127.0.0.1:0", False) as address:
        host, _, port = address[6:].rpartition(":")
        with socket.create_connection((host, int(port)), timeout=5.0) as conn:
            conn.sendall(b"?")
            data = b""
            while b">" not in data:
                data += conn.recv(256)
        assert b"<Alarm|MPos:0.000,0.000,0.000" in data  # GRBL waits for $H
    with _serving("modbus", SIM_RIG, None, True) as path:
        assert path.startswith("/dev/pts/")
        mb = ModbusBus(path)
        try:
            assert ModbusLight(mb, 10, 0, "key").is_on() is False
        finally:
            mb.close()

"""Driver round-trip latency per protocol over the twins, and pose-to-capture time.

Each latency is given as a ratio against a baseline measured in the same run on the same
kind of transport: a raw write + read of the same number of bytes through an echo on a pty
(Dynamixel, GRBL, Modbus RTU) or a 127.0.0.1 TCP socket (Modbus TCP). The ratio is what
the protocol stack (dynamixel-sdk / pymodbus / our GRBL reader, plus the twin) costs on top
of the bare transport.

Pose-to-capture: one grid step (x += 10 mm, one uv sample of a 100-sample, 1 m slab) through
the drivers, then one capture that postdates the move; reported in simulated seconds and as
a ratio against the ideal — the step's trapezoidal move time plus one frame period.

Usage: ``python benchmarks/drivers.py [--json PATH] [--n 200] [--no-sim]``.
"""

from __future__ import annotations

import argparse
import json
import os
import select
import socket
import statistics
import threading
from collections.abc import Callable
from pathlib import Path

import serial
from _timing import time_runs

from lightslab.daemon import open_rig_with_twins
from lightslab.drivers import (
    DynamixelAxis,
    DynamixelBus,
    GrblController,
    ModbusAxis,
    ModbusBus,
)
from lightslab.simulation.twins import (
    DynamixelTwin,
    GrblTwin,
    ModbusTwin,
    MotionPlant,
    Pty,
)

REPO = Path(__file__).resolve().parents[1]


def _median_ms(fn: Callable[[], object], n: int) -> float:
    return time_runs(fn, repeat=n, warmup=5).median_ms


def pty_echo_baseline(n: int, request: int, reply: int) -> float:
    """Write ``request`` bytes to a pty with pyserial, an echo thread answers ``reply``."""
    pty = Pty()
    stop = threading.Event()

    def echo() -> None:
        while not stop.is_set():
            r, _, _ = select.select([pty.master_fd], [], [], 0.05)
            if r:
                os.read(pty.master_fd, 4096)
                os.write(pty.master_fd, b"\x55" * reply)

    th = threading.Thread(target=echo, daemon=True)
    th.start()
    ser = serial.Serial(pty.path, 57600, timeout=1.0)
    payload = b"\xaa" * request

    def once() -> None:
        ser.write(payload)
        ser.read(reply)

    try:
        return _median_ms(once, n)
    finally:
        stop.set()
        th.join()
        ser.close()
        pty.close()


def tcp_echo_baseline(n: int, request: int, reply: int) -> float:
    server = socket.create_server(("127.0.0.1", 0))
    port = server.getsockname()[1]

    def serve() -> None:
        conn, _ = server.accept()
        with conn:
            while data := conn.recv(4096):
                del data
                conn.sendall(b"\x55" * reply)

    th = threading.Thread(target=serve, daemon=True)
    th.start()
    client = socket.create_connection(("127.0.0.1", port))
    client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    payload = b"\xaa" * request

    def once() -> None:
        client.sendall(payload)
        got = 0
        while got < reply:
            got += len(client.recv(4096))

    try:
        return _median_ms(once, n)
    finally:
        client.close()
        th.join(timeout=1.0)
        server.close()


def latency_rows(n: int) -> list[dict[str, object]]:
    plant = MotionPlant(time_scale=20.0)
    rows: list[dict[str, object]] = []
    with DynamixelTwin(plant) as twin:
        bus = DynamixelBus(twin.path)
        pan = DynamixelAxis(bus, 1, "pan", (-1.3, 1.3))
        ms = _median_ms(pan.position, n)
        base = pty_echo_baseline(n, 14, 15)  # read instruction 14 B, status with 4 B data 15 B
        rows.append({"protocol": "dynamixel (read present position)", "ms": ms,
                     "baseline_ms": base, "baseline": "pty echo 14/15 B"})
        bus.close()
    for transport in ("tcp", "rtu"):
        with ModbusTwin(plant, transport=transport) as twin:
            mb = ModbusBus(twin.path, timeout=0.5)
            axis = ModbusAxis(mb, 3, "turntable", (-6.9, 6.9), 5729.58)
            ms = _median_ms(axis.position, n)
            if transport == "tcp":
                base = tcp_echo_baseline(n, 12, 13)
                label = "tcp echo 12/13 B"
            else:
                base = pty_echo_baseline(n, 8, 9)
                label = "pty echo 8/9 B"
            rows.append({"protocol": f"modbus {transport} (read 2 registers)", "ms": ms,
                         "baseline_ms": base, "baseline": label})
            mb.close()
    with GrblTwin(plant) as twin:
        ctl = GrblController(twin.path, {"X": 1.0, "Y": 1.0})  # mm
        ms = _median_ms(ctl.status, n)
        base = pty_echo_baseline(n, 1, 60)
        rows.append({"protocol": "grbl (? status report)", "ms": ms, "baseline_ms": base,
                     "baseline": "pty echo 1/60 B"})
        ctl.close()
    for r in rows:
        r["ratio"] = float(r["ms"]) / float(r["baseline_ms"])  # type: ignore[arg-type]
    return rows


def pose_to_capture(use_sim: bool, steps: int = 3) -> dict[str, float]:
    scene = REPO / "configs" / "scenes" / "default.yaml" if use_sim else None
    rig, twins = open_rig_with_twins(REPO / "configs" / "rigs" / "sim.yaml", time_scale=1.0,
                                     scene=scene)
    try:
        rig.home(timeout=60.0)
        pose = {"x": 0.0, "y": 0.0, "pan": 0.0, "tilt": 0.0, "turntable": 0.0}
        rig.move_pose(pose)
        rig.capture()
        clock = twins.plant.clock
        measured, ideal = [], []
        for k in range(steps):
            pose = {**pose, "x": 10.0 * (k + 1)}  # mm
            t0 = clock.now()
            duration = twins.plant.spec("x")
            rig.move_pose(pose)
            eta = 10.0 / duration.v_max + duration.v_max / duration.a_max
            if duration.v_max**2 / duration.a_max > 10.0:  # triangular profile
                eta = 2.0 * (10.0 / duration.a_max) ** 0.5
            rig.capture()
            measured.append(clock.now() - t0)
            ideal.append(eta + 1.0 / rig.camera.fps if rig.camera else eta)
        m, i = statistics.median(measured), statistics.median(ideal)
        return {"pose_to_capture_s": m, "ideal_s": i, "ratio": m / i}
    finally:
        rig.close()
        twins.close()


def main() -> None:
    ap = argparse.ArgumentParser(description="Driver latency and pose-to-capture benchmark.")
    ap.add_argument("--json", type=Path, help="write the results here")
    ap.add_argument("--n", type=int, default=200, help="round trips per protocol")
    ap.add_argument("--no-sim", action="store_true",
                    help="kinematic plant + pattern camera instead of the MuJoCo scene")
    args = ap.parse_args()
    rows = latency_rows(args.n)
    pose = pose_to_capture(not args.no_sim)
    result = {"latency": rows, "pose_to_capture": pose, "n": args.n,
              "renderer": "pattern" if args.no_sim else "mujoco default scene"}
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))
    print(f"{'protocol':38s} {'median ms':>10s} {'baseline ms':>12s} {'ratio':>7s}  baseline")
    for r in rows:
        print(f"{r['protocol']:38s} {r['ms']:10.3f} {r['baseline_ms']:12.3f} "
              f"{r['ratio']:7.2f}  {r['baseline']}")
    print(f"{'pose-to-capture, one grid step (sim s)':38s} {pose['pose_to_capture_s']:10.3f} "
          f"{pose['ideal_s']:12.3f} {pose['ratio']:7.2f}  ideal: profile move + 1 frame")


if __name__ == "__main__":
    main()

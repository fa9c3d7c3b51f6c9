"""One full pose (x, y, pan, tilt, turntable) through GRBL, Dynamixel and Modbus at once,
against twins moving the MuJoCo rig, then one capture through the OpenCV camera driver
that must match a direct render of that pose."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lightslab.daemon import open_rig_with_twins
from lightslab.drivers import (
    Axis,
    Camera,
    DynamixelAxis,
    GrblAxis,
    Interlock,
    Light,
    ModbusAxis,
    SoftLimitError,
)

REPO = Path(__file__).resolve().parents[1]
SIM_RIG = REPO / "configs" / "rigs" / "sim.yaml"
SCENE = REPO / "configs" / "scenes" / "default.yaml"
POSE = {"x": 120.0, "y": -80.0, "pan": 0.15, "tilt": -0.1, "turntable": 0.6}  # mm, rad


@pytest.fixture(scope="module")
def rig_and_twins():
    rig, twins = open_rig_with_twins(SIM_RIG, time_scale=20.0, scene=SCENE)
    yield rig, twins
    rig.close()
    twins.close()


def _psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return 99.0 if mse == 0 else 10.0 * np.log10(255.0**2 / mse)


def test_full_pose_through_three_protocols_then_capture(rig_and_twins) -> None:
    rig, twins = rig_and_twins
    assert isinstance(rig.axes["x"], GrblAxis) and isinstance(rig.axes["pan"], DynamixelAxis)
    assert isinstance(rig.axes["turntable"], ModbusAxis)
    assert all(isinstance(a, Axis) for a in rig.axes.values())
    assert isinstance(rig.camera, Camera) and isinstance(rig.lights["key"], Light)
    assert isinstance(rig.interlocks["door"], Interlock)
    rig.home(timeout=30.0)
    rig.move_pose(POSE, timeout=30.0)
    reached = rig.positions()
    for name, target in POSE.items():
        assert abs(reached[name] - target) <= rig.axes[name].tolerance, name
    world = twins.sim_rig.joint_positions()
    for name, target in POSE.items():
        assert world[name] == pytest.approx(target, abs=rig.axes[name].tolerance), name
    frame = rig.capture()
    captured_rgb = frame.image[..., ::-1]  # OpenCV delivers BGR
    with twins.plant.lock:
        twins.sim_rig.set_joint_positions(POSE)
        direct = twins.sim_rig.render()
        twins.sim_rig.set_joint_positions({**POSE, "turntable": POSE["turntable"] + 0.3})
        other = twins.sim_rig.render()
    assert captured_rgb.shape == direct.shape
    match = _psnr(captured_rgb, direct)
    assert match > 35.0, f"capture vs direct render: PSNR {match:.1f} dB"
    assert _psnr(captured_rgb, other) < match - 10.0  # the comparison can fail


def test_pose_outside_limits_sends_nothing(rig_and_twins) -> None:
    rig, twins = rig_and_twins
    before = {p: getattr(t, "requests", getattr(t, "lines_received", 0))
              for p, t in twins.twins.items()}
    with pytest.raises(SoftLimitError, match="tilt"):
        rig.move_pose({**POSE, "tilt": 1.2})
    after = {p: getattr(t, "requests", getattr(t, "lines_received", 0))
             for p, t in twins.twins.items()}
    assert after == before

"""The Dynamixel driver against the Protocol 2.0 bus twin on a pty (dynamixel-sdk's
PortHandler underneath, no mocks between driver and bytes)."""

from __future__ import annotations

import math
import struct
import time

import dynamixel_sdk as dxl
import numpy as np
import pytest

from lightslab.drivers import (
    CommunicationError,
    DynamixelAxis,
    DynamixelBus,
    HardwareFault,
    SoftLimitError,
    sync_move,
    sync_wait_settled,
)
from lightslab.simulation.twins import (
    DynamixelServo,
    DynamixelTwin,
    MotionPlant,
    crc16,
    stuff,
    unstuff,
)

TIME_SCALE = 20.0
PAN_LIMITS = (-1.3, 1.3)


@pytest.fixture
def plant(request: pytest.FixtureRequest) -> MotionPlant:
    return MotionPlant(time_scale=getattr(request, "param", TIME_SCALE))


@pytest.fixture
def twin(plant: MotionPlant):
    with DynamixelTwin(plant) as t:
        yield t


@pytest.fixture
def bus(twin: DynamixelTwin):
    b = DynamixelBus(twin.path, 57600, retries=3, recover_s=0.05)
    yield b
    b.close()


@pytest.fixture
def pan(bus: DynamixelBus) -> DynamixelAxis:
    return DynamixelAxis(bus, 1, "pan", PAN_LIMITS, tolerance=3e-3, velocity=1.5,
                         acceleration=6.0)


@pytest.fixture
def tilt(bus: DynamixelBus) -> DynamixelAxis:
    return DynamixelAxis(bus, 2, "tilt", (-1.0, 1.0), tolerance=3e-3)


def test_crc_and_stuffing_match_the_sdk() -> None:
    rng = np.random.default_rng(0)
    ph = dxl.Protocol2PacketHandler()
    for _ in range(50):
        data = bytes(rng.integers(0, 256, int(rng.integers(1, 60)), dtype=np.uint8))
        assert crc16(data) == ph.updateCRC(0, list(data), len(data))
    body = bytes([0x03, 0xFF, 0xFF, 0xFD, 0x10])
    assert stuff(body) == bytes([0x03, 0xFF, 0xFF, 0xFD, 0xFD, 0x10])
    assert unstuff(stuff(body)) == body


def test_port_handler_opens_the_pty_and_pings(pan: DynamixelAxis, tilt: DynamixelAxis) -> None:
    info = pan.info()
    assert (info.model, info.firmware) == ("1020", "48")
    assert tilt.info().model == "1020"


def test_move_reaches_target_in_profile_time(pan: DynamixelAxis, plant: MotionPlant) -> None:
    pan.enable()
    t0 = time.monotonic()
    pan.move_to(0.9)
    eta_sim = plant.eta("pan")
    pan.wait_settled(timeout=5.0)
    wall = time.monotonic() - t0
    assert abs(pan.position() - 0.9) <= pan.tolerance
    # Trapezoid at 1.5 rad/s, 6 rad/s^2 (written as profile registers): 0.9/1.5 + 1.5/6.
    assert eta_sim == pytest.approx(0.9 / 1.5 + 1.5 / 6.0, rel=0.05)
    assert wall >= 0.8 * eta_sim / TIME_SCALE


def test_sync_write_and_sync_read_move_both(pan: DynamixelAxis, tilt: DynamixelAxis,
                                            plant: MotionPlant) -> None:
    sync_move([pan, tilt], [-0.5, 0.4])
    sync_wait_settled([pan, tilt], timeout=5.0)
    assert plant.position("pan") == pytest.approx(-0.5, abs=3e-3)
    assert plant.position("tilt") == pytest.approx(0.4, abs=3e-3)


def test_ticks_radians_with_zero_offset_and_direction(plant: MotionPlant) -> None:
    servo = DynamixelServo(1, "pan", zero_ticks=2100, direction=-1)
    with DynamixelTwin(plant, [servo]) as twin:
        bus = DynamixelBus(twin.path)
        try:
            axis = DynamixelAxis(bus, 1, "pan", PAN_LIMITS, zero_ticks=2100, direction=-1)
            axis.move_to(0.5)
            axis.wait_settled(5.0)
            assert plant.position("pan") == pytest.approx(0.5, abs=3e-3)
            raw = bus.read("pan", 1, 132, 4)
            assert struct.unpack("<i", raw)[0] == round(2100 - 0.5 * 4096 / (2 * math.pi))
        finally:
            bus.close()


def test_home_goes_to_zero(pan: DynamixelAxis, plant: MotionPlant) -> None:
    pan.move_to(0.6)
    pan.wait_settled(5.0)
    pan.home(timeout=5.0)
    assert pan.homed and abs(plant.position("pan")) <= 3e-3


def test_soft_limit_refused_before_anything_is_sent(pan: DynamixelAxis,
                                                    twin: DynamixelTwin) -> None:
    before = twin.requests
    with pytest.raises(SoftLimitError, match="pan"):
        pan.move_to(1.31)
    with pytest.raises(SoftLimitError):
        sync_move([pan], [math.nan])
    assert twin.requests == before


@pytest.mark.parametrize("kind", ["drop", "late", "garble"])
def test_transient_reply_faults_are_retried(kind: str, pan: DynamixelAxis,
                                            twin: DynamixelTwin, plant: MotionPlant) -> None:
    pan.move_to(0.3)
    pan.wait_settled(5.0)
    twin.faults.inject(kind, count=2, value=0.06)
    assert pan.position() == pytest.approx(0.3, abs=3e-3)
    assert twin.faults.fired[kind] == 2
    pan.move_to(-0.2)  # the bus is usable afterwards
    pan.wait_settled(5.0)
    assert plant.position("pan") == pytest.approx(-0.2, abs=3e-3)


def test_dead_servo_is_a_typed_timeout_not_a_hang(pan: DynamixelAxis,
                                                  twin: DynamixelTwin) -> None:
    twin.faults.inject("drop", count=100)
    t0 = time.monotonic()
    with pytest.raises(CommunicationError) as err:
        pan.position()
    assert err.value.device == "pan" and err.value.fault == "timeout"
    assert time.monotonic() - t0 < 2.0


@pytest.mark.parametrize(("kind", "fault"), [("overload", "overload"),
                                             ("overheat", "overheating")])
def test_hardware_errors_are_typed_and_reboot_recovers(
    kind: str, fault: str, pan: DynamixelAxis, twin: DynamixelTwin, plant: MotionPlant,
) -> None:
    pan.move_to(1.2)
    twin.faults.inject(kind, target=1)
    with pytest.raises(HardwareFault) as err:
        pan.wait_settled(5.0)
    assert err.value.device == "pan" and fault in err.value.faults
    stopped_at = plant.position("pan")
    assert PAN_LIMITS[0] <= stopped_at <= PAN_LIMITS[1]
    assert pan.faults() == (fault,)
    pan.clear_faults()  # reboot, then torque back on
    assert pan.faults() == ()
    pan.move_to(0.1)
    pan.wait_settled(5.0)
    assert plant.position("pan") == pytest.approx(0.1, abs=3e-3)


# real time: the move must still be under way when the fault lands, even on a loaded machine
@pytest.mark.parametrize("plant", [1.0], indirect=True)
def test_group_sync_read_detects_a_fault_while_settling(
    pan: DynamixelAxis, tilt: DynamixelAxis, twin: DynamixelTwin,
) -> None:
    sync_move([pan, tilt], [1.0, -0.8])
    twin.faults.inject("overload", target=2)
    with pytest.raises(HardwareFault) as err:
        sync_wait_settled([pan, tilt], timeout=5.0)
    assert err.value.device == "tilt"

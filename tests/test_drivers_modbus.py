"""The Modbus driver (pymodbus client) against the pymodbus-server twin, over TCP on
127.0.0.1 and over RTU on a pty."""

from __future__ import annotations

import math
import time

import pytest

from lightslab.drivers import (
    AlarmError,
    CommandRejected,
    CommunicationError,
    ModbusAxis,
    ModbusBus,
    ModbusInterlock,
    ModbusLight,
    SoftLimitError,
)
from lightslab.simulation.twins import ModbusTwin, MotionPlant

TIME_SCALE = 20.0
COUNTS_PER_RAD = 36000.0 / (2 * math.pi)
LIMITS = (-6.9, 6.9)


@pytest.fixture
def plant() -> MotionPlant:
    return MotionPlant(time_scale=TIME_SCALE)


@pytest.fixture(params=["tcp", "rtu"])
def twin(request: pytest.FixtureRequest, plant: MotionPlant):
    with ModbusTwin(plant, transport=request.param) as t:
        yield t


@pytest.fixture
def bus(twin: ModbusTwin):
    b = ModbusBus(twin.path, timeout=0.2, retries=3, recover_s=0.02)
    yield b
    b.close()


@pytest.fixture
def turntable(bus: ModbusBus) -> ModbusAxis:
    return ModbusAxis(bus, 3, "turntable", LIMITS, COUNTS_PER_RAD, tolerance=2e-3)


def test_identity_and_homing(turntable: ModbusAxis, plant: MotionPlant) -> None:
    info = turntable.info()
    assert info.model == "0x5a01" and info.firmware == "1.2"
    turntable.move_to(1.0)
    turntable.wait_settled(5.0)
    assert not turntable.status().homed
    turntable.home(timeout=5.0)
    st = turntable.status()
    assert st.homed and not st.moving and abs(st.position) < 1e-3
    assert plant.homed("turntable")


def test_move_reaches_target_with_profile_timing(turntable: ModbusAxis,
                                                 plant: MotionPlant) -> None:
    t0 = time.monotonic()
    turntable.move_to(2.0)
    eta = plant.eta("turntable")
    turntable.wait_settled(5.0)
    assert abs(turntable.position() - 2.0) <= turntable.tolerance
    assert time.monotonic() - t0 >= 0.8 * eta / TIME_SCALE
    assert eta > 1.0  # 2 rad at 0.8 rad/s is not instantaneous in simulated time


def test_light_coil_and_interlock_read_back(bus: ModbusBus, twin: ModbusTwin) -> None:
    light = ModbusLight(bus, 10, 0, "key")
    light.set(True)
    assert light.is_on()
    light.set(False)
    assert not light.is_on()
    door = ModbusInterlock(bus, 10, 0, "door")
    assert door.is_closed()
    twin.interlock_closed = False
    assert not door.is_closed()


def test_soft_limit_refused_before_sending(turntable: ModbusAxis, twin: ModbusTwin) -> None:
    before = twin.requests
    with pytest.raises(SoftLimitError, match="turntable"):
        turntable.move_to(7.0)
    assert twin.requests == before


@pytest.mark.parametrize("kind", ["drop", "late", "garble"])
def test_transient_faults_are_retried(kind: str, turntable: ModbusAxis,
                                      twin: ModbusTwin) -> None:
    turntable.move_to(0.5)
    turntable.wait_settled(5.0)
    twin.faults.inject(kind, count=2, value=0.3)
    assert turntable.position() == pytest.approx(0.5, abs=2e-3)
    # RTU has no transaction id: a late reply may answer the retry while the twin is still
    # taking the second fault, so wait (bounded) for it to be consumed.
    deadline = time.monotonic() + 3.0
    while twin.faults.fired[kind] < 2 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert twin.faults.fired[kind] == 2
    assert turntable.position() == pytest.approx(0.5, abs=2e-3)


def test_busy_exception_is_retried_other_codes_are_typed(turntable: ModbusAxis,
                                                         twin: ModbusTwin) -> None:
    twin.faults.inject("exception", count=2, value=6)  # device busy: retry
    turntable.position()
    twin.faults.inject("exception", value=2)  # illegal data address: no retry
    with pytest.raises(CommandRejected) as err:
        turntable.position()
    assert err.value.device == "turntable" and err.value.fault == "modbus_exception_2"


def test_dead_link_is_a_typed_timeout(turntable: ModbusAxis, twin: ModbusTwin) -> None:
    twin.faults.inject("drop", count=100)
    t0 = time.monotonic()
    with pytest.raises(CommunicationError) as err:
        turntable.position()
    assert err.value.fault == "timeout"
    assert time.monotonic() - t0 < 3.0


@pytest.mark.parametrize(("kind", "fault"), [("overload", "overload"),
                                             ("limit", "limit_switch")])
def test_drive_alarms_are_typed_and_reset_recovers(kind: str, fault: str,
                                                   turntable: ModbusAxis, twin: ModbusTwin,
                                                   plant: MotionPlant) -> None:
    turntable.move_to(3.0)
    time.sleep(0.01)
    twin.faults.inject(kind, target=3)
    with pytest.raises(AlarmError) as err:
        turntable.wait_settled(5.0)
    assert err.value.device == "turntable" and fault in err.value.faults
    assert LIMITS[0] <= plant.position("turntable") <= LIMITS[1]
    with pytest.raises(AlarmError):  # the drive refuses motion while in alarm
        turntable.move_to(0.0)
    turntable.clear_faults()
    assert turntable.faults() == ()
    turntable.move_to(0.0)
    turntable.wait_settled(5.0)
    assert abs(plant.position("turntable")) < 2e-3

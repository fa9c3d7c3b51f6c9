"""The GRBL driver (pyserial) against the GRBL 1.1 emulator on a pty. Gantry axes in mm
(scale 1.0: GRBL's wire unit is the joint's)."""

from __future__ import annotations

import time

import pytest

from lightslab.drivers import (
    AlarmError,
    CommandRejected,
    CommunicationError,
    GrblAxis,
    GrblController,
    SoftLimitError,
    grbl_move,
    parse_status,
)
from lightslab.simulation.twins import GrblTwin, MotionPlant

TIME_SCALE = 20.0


@pytest.fixture
def plant() -> MotionPlant:
    return MotionPlant(time_scale=TIME_SCALE)


@pytest.fixture
def twin(plant: MotionPlant):
    with GrblTwin(plant) as t:
        yield t


@pytest.fixture
def ctl(twin: GrblTwin):
    c = GrblController(twin.path, {"X": 1.0, "Y": 1.0}, timeout=0.5, retries=3)
    yield c
    c.close()


@pytest.fixture
def axes(ctl: GrblController) -> tuple[GrblAxis, GrblAxis]:
    x = GrblAxis(ctl, "X", "x", (-450.0, 450.0), tolerance=0.1)
    y = GrblAxis(ctl, "Y", "y", (-200.0, 200.0), tolerance=0.1)
    x.home(timeout=10.0)
    return x, y


def test_parse_status_reports() -> None:
    st = parse_status("<Idle|MPos:1.000,-2.500,0.000|FS:0,0>")
    assert (st.state, st.mpos, st.feed) == ("Idle", (1.0, -2.5, 0.0), 0.0)
    st = parse_status("<Hold:0|MPos:0.000,0.000,0.000|Bf:15,128|FS:500,0|Pn:XY>")
    assert (st.state, st.sub, st.blocks_free, st.rx_free, st.pins) == ("Hold", 0, 15, 128, "XY")
    with pytest.raises(ValueError, match="not a GRBL status"):
        parse_status("<Idle MPos>")


def test_startup_alarm_then_home_and_move(ctl: GrblController, plant: MotionPlant) -> None:
    assert ctl.status().state == "Alarm"  # homing enabled: locked until $H
    x = GrblAxis(ctl, "X", "x", (-450.0, 450.0))
    with pytest.raises(CommandRejected, match="error:9"):
        ctl.command("G0 X1")
    x.home(timeout=10.0)
    assert ctl.status().state == "Idle" and x.status().homed
    x.move_to(300.0)
    x.wait_settled(5.0)
    assert x.position() == pytest.approx(300.0, abs=0.1)
    assert plant.position("x") == pytest.approx(300.0, abs=0.1)
    assert "1.1h" in x.info().firmware


def test_two_axes_in_one_line(axes: tuple[GrblAxis, GrblAxis], plant: MotionPlant) -> None:
    x, y = axes
    grbl_move([x, y], [-200.0, 150.0])
    x.wait_settled(5.0)
    y.wait_settled(5.0)
    assert (plant.position("x"), plant.position("y")) == pytest.approx((-200.0, 150.0), abs=0.1)


def test_character_counting_never_overflows(axes: tuple[GrblAxis, GrblAxis],
                                            ctl: GrblController, twin: GrblTwin) -> None:
    # 60 short moves, each ~30 bytes: far more than the 128-byte RX buffer at once.
    pending = [ctl.send(f"G90 G1 X{0.5 * (i % 7):.3f} Y{0.3 * (i % 5):.3f} F30000")
               for i in range(60)]
    for p in pending:
        assert p.done.wait(10.0) and p.reply == "ok"
    assert twin.rx_overflows == 0
    assert ctl.max_in_flight <= 128 and twin.max_rx_fill <= 128
    assert twin.lines_received >= 60


def test_jog_and_jog_cancel(axes: tuple[GrblAxis, GrblAxis], ctl: GrblController,
                            plant: MotionPlant) -> None:
    ctl.jog("X", 300.0, 50.0)
    time.sleep(0.05)
    assert ctl.status().state == "Jog"
    ctl.jog_cancel()
    time.sleep(0.05)
    st = ctl.status()
    assert st.state == "Idle" and 0.0 < plant.position("x") < 300.0
    with pytest.raises(CommandRejected, match="error:15"):  # raw jog beyond the travel
        ctl.jog("X", 5000.0, 50.0)
    x, _ = axes
    with pytest.raises(SoftLimitError):  # the axis checks its soft limits first
        x.jog(600.0, 50.0)
    x.jog(-50.0, 100.0)
    x.wait_settled(5.0)
    assert plant.position("x") == pytest.approx(st.mpos[0] - 50.0, abs=0.1)


def test_feed_hold_resume_and_soft_reset(axes: tuple[GrblAxis, GrblAxis],
                                         ctl: GrblController, plant: MotionPlant) -> None:
    x, _ = axes
    ctl.move({"X": 400.0}, feed=50.0)  # 8 s simulated, 0.4 s wall: room to hold mid-move
    x.goal = 400.0
    time.sleep(0.05)
    ctl.feed_hold()
    time.sleep(0.05)
    st = ctl.status()
    assert st.state == "Hold" and st.sub == 0
    held = plant.position("x")
    assert 0.0 < held < 400.0
    ctl.resume()
    x.wait_settled(5.0)
    assert plant.position("x") == pytest.approx(400.0, abs=0.1)
    x.move_to(-400.0)
    time.sleep(0.02)
    x.stop()  # hold then reset: position kept, no alarm
    assert ctl.status().state == "Idle" and ctl.alarm is None


def test_soft_limit_refused_before_sending(axes: tuple[GrblAxis, GrblAxis],
                                           twin: GrblTwin) -> None:
    x, _ = axes
    before = twin.lines_received
    with pytest.raises(SoftLimitError, match="x"):
        x.move_to(460.0)
    assert twin.lines_received == before


@pytest.mark.parametrize("kind", ["drop", "garble", "late"])
def test_lost_or_garbled_answers_recover(kind: str, axes: tuple[GrblAxis, GrblAxis],
                                         twin: GrblTwin, plant: MotionPlant) -> None:
    x, _ = axes
    twin.faults.inject(kind, value=0.7)
    x.move_to(250.0)  # the ok is lost/garbled/late: resync and re-send (absolute: safe)
    x.wait_settled(5.0)
    assert plant.position("x") == pytest.approx(250.0, abs=0.1)
    twin.faults.inject(kind, count=2, value=0.3)  # a status report lost/garbled
    assert x.position() == pytest.approx(250.0, abs=0.1)


def test_dead_controller_is_a_typed_timeout(axes: tuple[GrblAxis, GrblAxis],
                                            twin: GrblTwin) -> None:
    x, _ = axes
    twin.faults.inject("drop", count=1000)
    t0 = time.monotonic()
    with pytest.raises(CommunicationError):
        x.position()
    assert time.monotonic() - t0 < 3.0


def test_alarm_and_limit_trip_are_typed(axes: tuple[GrblAxis, GrblAxis], ctl: GrblController,
                                        twin: GrblTwin, plant: MotionPlant) -> None:
    x, _ = axes
    x.move_to(-400.0)
    time.sleep(0.02)
    twin.faults.inject("limit", target="X")
    with pytest.raises(AlarmError) as err:
        x.wait_settled(5.0)
    assert "ALARM:1" in err.value.faults and "hard_limit" in err.value.faults
    assert -450.0 <= plant.position("x") <= 450.0
    with pytest.raises(AlarmError):
        x.move_to(0.0)
    x.clear_faults()
    x.home(10.0)
    twin.faults.inject("alarm", value=3)
    time.sleep(0.02)
    with pytest.raises(AlarmError, match="ALARM:3"):
        x.wait_settled(2.0)
    x.clear_faults()
    x.move_to(100.0)
    x.wait_settled(5.0)
    assert plant.position("x") == pytest.approx(100.0, abs=0.1)


def test_error_codes_are_typed(axes: tuple[GrblAxis, GrblAxis], ctl: GrblController) -> None:
    with pytest.raises(CommandRejected) as err:
        ctl.command("G5 X1")
    assert err.value.fault == "error:20"
    with pytest.raises(CommandRejected, match="error:3"):
        ctl.command("$Q")


def test_controller_soft_limits_guard_a_misconfigured_axis(ctl: GrblController,
                                                          plant: MotionPlant) -> None:
    """Driver limits wider than the machine's travel: GRBL's own soft limits (ALARM:2)
    still keep the axis inside."""
    wide = GrblAxis(ctl, "X", "x", (-2000.0, 2000.0))
    wide.home(10.0)
    with pytest.raises(AlarmError, match="ALARM:2"):
        wide.move_to(1500.0)
        wide.wait_settled(2.0)
    assert -500.0 <= plant.position("x") <= 500.0

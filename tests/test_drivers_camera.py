"""The OpenCV camera driver against the sim camera twin (a ``cv2.VideoCapture``
look-alike: a loopback V4L2 device cannot be created here, see the twin's docstring)."""

from __future__ import annotations

import time

import cv2
import numpy as np
import pytest

from lightslab.drivers import Camera, FrameError, OpenCVCamera
from lightslab.simulation.twins import MotionPlant, SimCameraTwin, pattern_renderer

TIME_SCALE = 20.0
FPS = 30.0


@pytest.fixture
def plant() -> MotionPlant:
    return MotionPlant(time_scale=TIME_SCALE)


@pytest.fixture
def twin(plant: MotionPlant) -> SimCameraTwin:
    return SimCameraTwin(plant, width=96, height=64, fps=FPS, buffers=4)


@pytest.fixture
def camera(twin: SimCameraTwin) -> OpenCVCamera:
    return OpenCVCamera(twin, "camera", fps=FPS, exposure_s=0.01, gain_db=0.0, buffers=4,
                        time_base=twin.now)


def test_is_a_camera_and_sets_exposure_and_gain(camera: OpenCVCamera,
                                                twin: SimCameraTwin) -> None:
    assert isinstance(camera, Camera)
    camera.configure(exposure_s=0.02, gain_db=6.0)
    assert twin.auto_exposure == 1 and twin.exposure_s == pytest.approx(0.02)
    assert twin.get(cv2.CAP_PROP_EXPOSURE) == pytest.approx(200.0)  # 100 us units
    frame = camera.capture()
    assert frame.exposure_s == pytest.approx(0.02) and frame.gain_db == pytest.approx(6.0)
    assert frame.image.shape == (64, 96, 3) and frame.image.dtype == np.uint8
    dim = camera.capture()
    camera.configure(exposure_s=0.005, gain_db=0.0)
    darker = camera.capture()
    assert darker.image.mean() < dim.image.mean()


def test_no_frame_predates_the_move(camera: OpenCVCamera, twin: SimCameraTwin,
                                    plant: MotionPlant) -> None:
    camera.capture()
    plant.move("x", 200.0)  # mm
    plant.clock.sleep(plant.eta("x") + 0.2)  # buffers fill with frames of the move
    t_settled = twin.now()
    flushed = camera.frames_flushed
    frame = camera.capture(not_before_s=t_settled)
    assert frame.timestamp_s >= t_settled
    assert camera.frames_flushed > flushed  # stale buffered frames were discarded
    expected = pattern_renderer(96, 64)(plant.positions_at(t_settled), 0.01, 0.0)
    assert np.array_equal(frame.image, cv2.cvtColor(expected, cv2.COLOR_RGB2BGR))


def test_dropped_frames_are_detected(camera: OpenCVCamera, twin: SimCameraTwin) -> None:
    for _ in range(3):
        camera.capture()
    twin.faults.inject("frame_drop", count=3)
    seen = [camera.capture().dropped_before for _ in range(4)]
    assert sum(seen) == 3 and camera.frames_dropped == 3


def test_stale_frame_fault_is_discarded(camera: OpenCVCamera, twin: SimCameraTwin) -> None:
    first = camera.capture()
    twin.faults.inject("stale_frame")
    second = camera.capture()
    assert second.timestamp_s > first.timestamp_s and second.sequence == first.sequence + 1
    assert twin.faults.fired["stale_frame"] == 1


def test_no_fresh_frame_is_a_typed_error_not_a_hang(camera: OpenCVCamera,
                                                    twin: SimCameraTwin) -> None:
    twin.grab_timeout_s = 0.1
    twin.faults.inject("frame_drop", count=100000)
    t0 = time.monotonic()
    with pytest.raises(FrameError) as err:
        camera.capture(timeout=0.5)
    assert err.value.device == "camera"
    assert time.monotonic() - t0 < 2.0

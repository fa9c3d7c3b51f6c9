"""Drivers for the real rig: device protocols, backends (Dynamixel, Modbus, GRBL, OpenCV
camera), the rig file's ``devices:`` section and :class:`Rig`, which opens them all.

Units: each joint in its kind's unit (:func:`joint_unit`: millimetres for ``x``/``y``,
radians for ``pan``/``tilt``/``turntable``), times in seconds; each backend converts with
the rig file's ``scale_per_<unit>`` and ``zero_counts``. Every failure is a
typed :class:`DeviceError` naming the device and the fault.
"""

from ._camera import OpenCVCamera
from ._dynamixel import (
    HARDWARE_ERROR_BITS,
    DynamixelAxis,
    DynamixelBus,
    decode_hardware_error,
    sync_move,
    sync_wait_settled,
)
from ._errors import (
    AlarmError,
    CommandRejected,
    CommunicationError,
    DeviceError,
    DeviceTimeout,
    FrameError,
    HardwareFault,
    RigFileError,
    SoftLimitError,
)
from ._grbl import GrblAxis, GrblController, GrblStatus, grbl_move, parse_status
from ._modbus import ModbusAxis, ModbusBus, ModbusInterlock, ModbusLight, ModbusRegisterMap
from ._protocols import Axis, AxisStatus, Camera, DeviceInfo, Frame, Interlock, Light
from ._rig import DeviceReport, Rig
from ._rigfile import (
    JOINTS,
    CameraConfig,
    DevicesConfig,
    JointConfig,
    RigDevices,
    SignalConfig,
    joint_unit,
    load_rig_devices,
)

__all__ = [
    "HARDWARE_ERROR_BITS",
    "JOINTS",
    "AlarmError",
    "Axis",
    "AxisStatus",
    "Camera",
    "CameraConfig",
    "CommandRejected",
    "CommunicationError",
    "DeviceError",
    "DeviceInfo",
    "DeviceReport",
    "DeviceTimeout",
    "DevicesConfig",
    "DynamixelAxis",
    "DynamixelBus",
    "Frame",
    "FrameError",
    "GrblAxis",
    "GrblController",
    "GrblStatus",
    "HardwareFault",
    "Interlock",
    "JointConfig",
    "Light",
    "ModbusAxis",
    "ModbusBus",
    "ModbusInterlock",
    "ModbusLight",
    "ModbusRegisterMap",
    "OpenCVCamera",
    "Rig",
    "RigDevices",
    "RigFileError",
    "SignalConfig",
    "SoftLimitError",
    "decode_hardware_error",
    "grbl_move",
    "joint_unit",
    "load_rig_devices",
    "parse_status",
    "sync_move",
    "sync_wait_settled",
]

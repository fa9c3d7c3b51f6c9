"""Wire-protocol twins of the rig's devices: they speak the real bytes (Dynamixel
Protocol 2.0 on a pty, Modbus TCP/RTU through pymodbus's server, GRBL 1.1 on a pty) or the
``cv2.VideoCapture`` interface (the camera), and their joints move through trapezoidal
profiles in simulated time (:class:`MotionPlant`) over a world :class:`Plant` — the
built-in kinematic one, or the MuJoCo ``SimRig`` through :class:`SimRigPlant`.

Every twin takes fault injection through its ``faults`` (:class:`FaultInjector`).
"""

from ._camera import SimCameraTwin, pattern_renderer, sim_rig_renderer
from ._dynamixel import DynamixelServo, DynamixelTwin, crc16, status_packet, stuff, unstuff
from ._faults import FAULT_KINDS, Fault, FaultInjector, Pty
from ._grbl import GrblAxisMap, GrblTwin
from ._modbus import (
    DriveRegisters,
    ModbusDrive,
    ModbusIO,
    ModbusTwin,
    StatusBits,
    default_modbus_devices,
    free_tcp_port,
)
from ._plant import (
    JOINT_NAMES,
    JointSpec,
    KinematicPlant,
    MotionPlant,
    Plant,
    SimClock,
    Trapezoid,
    default_joint_specs,
)
from ._simrig import SimRigPlant, joint_specs_from_rig

__all__ = [
    "FAULT_KINDS",
    "JOINT_NAMES",
    "DriveRegisters",
    "DynamixelServo",
    "DynamixelTwin",
    "Fault",
    "FaultInjector",
    "GrblAxisMap",
    "GrblTwin",
    "JointSpec",
    "KinematicPlant",
    "ModbusDrive",
    "ModbusIO",
    "ModbusTwin",
    "MotionPlant",
    "Plant",
    "Pty",
    "SimCameraTwin",
    "SimClock",
    "SimRigPlant",
    "StatusBits",
    "Trapezoid",
    "crc16",
    "default_joint_specs",
    "default_modbus_devices",
    "free_tcp_port",
    "joint_specs_from_rig",
    "pattern_renderer",
    "sim_rig_renderer",
    "status_packet",
    "stuff",
    "unstuff",
]

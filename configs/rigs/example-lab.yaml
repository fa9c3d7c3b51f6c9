# An example real lab rig (edit the ports, ids and scales to match your wiring, then run
# `lightslab rig check configs/rigs/example-lab.yaml` before the first acquisition).
# The gantry geometry below is what the simulator and calibration assume; `devices:` is
# what the drivers open. Every key names its unit: x/y in mm (`limits_mm`, `velocity_mm_s`),
# pan/tilt/turntable in rad or deg (`limits_rad` or `limits_deg`); `scale_per_<unit>` is
# device units per joint unit; `zero_counts` the device reading at joint zero.
gantry:
  standoff_mm: 500
  x_travel_mm: [-500, 500]
  y_travel_mm: [-250, 250]
  pan_range_deg: [-80, 80]
  tilt_range_deg: [-60, 60]
  turntable_range_deg: [-400, 400]
camera:
  width: 1920
  height: 1080
  fx: 1450
  fy: 1450
devices:
  joints:
    # A GRBL 1.1 board (e.g. an Arduino CNC shield) drives the two gantry steppers.
    x:
      backend: grbl
      port: /dev/ttyACM0
      baud: 115200
      axis: X
      scale_per_mm: 1.0   # mm per mm (GRBL's wire unit; $100 steps/mm on the board)
      limits_mm: [-490, 490]
      travel_mm: [-500, 500] # limit switch to limit switch
      tolerance_mm: 0.05
      velocity_mm_s: 150
    y:
      backend: grbl
      port: /dev/ttyACM0
      baud: 115200
      axis: Y
      scale_per_mm: 1.0   # GRBL's wire unit is mm
      limits_mm: [-240, 240]
      travel_mm: [-250, 250]
      tolerance_mm: 0.05
      velocity_mm_s: 150
    # Two XM430-W350 on a U2D2 at 57600 baud: pan id 1, tilt id 2.
    pan:
      backend: dynamixel
      port: /dev/serial/by-id/usb-FTDI_USB__-__Serial_Converter_FT4TFSLJ-if00-port0
      baud: 57600
      id: 1
      zero_counts: 2048   # ticks when the camera faces the turntable axis
      scale_per_rad: 651.8986469044033 # ticks per rad
      limits_rad: [-1.2, 1.2]
      travel_rad: [-1.3962634, 1.3962634]
      tolerance_rad: 3.0e-3
      velocity_rad_s: 1.0
      acceleration_rad_s2: 4.0
    tilt:
      backend: dynamixel
      port: /dev/serial/by-id/usb-FTDI_USB__-__Serial_Converter_FT4TFSLJ-if00-port0
      baud: 57600
      id: 2
      zero_counts: 2071   # measured: the bracket sits 23 ticks off centre
      direction: -1            # servo mounted upside down
      scale_per_rad: 651.8986469044033
      limits_rad: [-0.9, 0.9]
      travel_rad: [-1.0471976, 1.0471976]
      tolerance_rad: 3.0e-3
      velocity_rad_s: 1.0
      acceleration_rad_s2: 4.0
    # A closed-loop stepper drive with a Modbus RTU port (RS-485 adapter) on the turntable.
    turntable:
      backend: modbus
      port: /dev/ttyUSB1
      baud: 38400
      parity: E
      id: 1
      # Rotary keys may be in degrees where the key says so (the drivers get radians).
      scale_per_deg: 100.0     # counts per degree (36000 per turn)
      zero_counts: 0
      limits_deg: [-360, 360]
      travel_deg: [-400, 400]
      tolerance_deg: 0.06
      timeout_s: 0.5
      registers: {target: 0, command: 2, status: 3, actual: 4, alarm_code: 6, model: 10, firmware: 11}
      status_bits: {in_position: 0, alarm: 1, homed: 2, moving: 3, limit: 4}
      commands: {move: 1, home: 2, reset: 4, stop: 8}
  camera:
    backend: opencv
    port: /dev/video0
    width: 1920
    height: 1080
    fourcc: MJPG
    fps: 30
    exposure_s: 0.008
    gain_db: 0.0
    buffers: 4
  # An Ethernet relay/IO box (Modbus TCP) switches the light hub and reads the door.
  lights:
    key: {backend: modbus, port: "tcp://192.168.1.60:502", id: 1, coil: 0}
    fill: {backend: modbus, port: "tcp://192.168.1.60:502", id: 1, coil: 1}
  interlocks:
    door: {backend: modbus, port: "tcp://192.168.1.60:502", id: 1, input: 0}

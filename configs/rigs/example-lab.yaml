# An example real lab rig (edit the ports, ids and scales to match your wiring, then run
# `lightslab rig check configs/rigs/example-lab.yaml` before the first acquisition).
# The gantry geometry below is what the simulator and calibration assume; `devices:` is
# what the drivers open. SI units in `devices:` (m for x/y, rad for pan/tilt/turntable);
# scale = device units per SI unit; zero = the device reading at joint zero.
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
      scale: 1000.0            # mm per m ($100 steps/mm set on the board itself)
      limits: [-0.49, 0.49]
      travel: [-0.5, 0.5]      # limit switch to limit switch
      tolerance: 5.0e-5
      velocity: 0.15
    y:
      backend: grbl
      port: /dev/ttyACM0
      baud: 115200
      axis: Y
      scale: 1000.0
      limits: [-0.24, 0.24]
      travel: [-0.25, 0.25]
      tolerance: 5.0e-5
      velocity: 0.15
    # Two XM430-W350 on a U2D2 at 57600 baud: pan id 1, tilt id 2.
    pan:
      backend: dynamixel
      port: /dev/serial/by-id/usb-FTDI_USB__-__Serial_Converter_FT4TFSLJ-if00-port0
      baud: 57600
      id: 1
      zero: 2048               # ticks when the camera faces the turntable axis
      scale: 651.8986469044033 # ticks per rad
      limits: [-1.2, 1.2]
      travel: [-1.3962634, 1.3962634]
      tolerance: 3.0e-3
      velocity: 1.0
      acceleration: 4.0
    tilt:
      backend: dynamixel
      port: /dev/serial/by-id/usb-FTDI_USB__-__Serial_Converter_FT4TFSLJ-if00-port0
      baud: 57600
      id: 2
      zero: 2071               # measured: the bracket sits 23 ticks off centre
      direction: -1            # servo mounted upside down
      scale: 651.8986469044033
      limits: [-0.9, 0.9]
      travel: [-1.0471976, 1.0471976]
      tolerance: 3.0e-3
      velocity: 1.0
      acceleration: 4.0
    # A closed-loop stepper drive with a Modbus RTU port (RS-485 adapter) on the turntable.
    turntable:
      backend: modbus
      port: /dev/ttyUSB1
      baud: 38400
      parity: E
      id: 1
      scale: 5729.5779513      # counts per rad (36000 per turn)
      zero: 0
      limits: [-6.28, 6.28]
      travel: [-6.981317, 6.981317]
      tolerance: 1.0e-3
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

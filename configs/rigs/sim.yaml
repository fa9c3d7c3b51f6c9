# Simulated light-field gantry (Levoy & Hanrahan 1996, fig. 9 and table II).
# Lengths in mm, angles in degrees; the simulator converts to SI (m, rad) for MuJoCo.
# World frame: z up, the turntable axis is the world z axis, the object centre the origin.
# The gantry plane is y = -standoff_mm; joint x moves along +x, joint y moves up (+z).
# One schema for the whole file (lightslab.lightfield.RigFile): the simulator, the drivers
# and `rig check` all read every section, and an unknown key anywhere is an error at its line.
gantry:
  standoff_mm: 500            # gantry plane to turntable axis (paper: 50 cm)
  x_travel_mm: [-500, 500]    # 100 cm x 50 cm per slab
  y_travel_mm: [-250, 250]
  pan_range_deg: [-80, 80]
  tilt_range_deg: [-60, 60]
  turntable_range_deg: [-400, 400]
  # Misalignment of a real head (calibration recovers these); all zero = ideal rig.
  cop_offset_mm: [0, 0, 0]    # centre of projection from the pan/tilt axes' intersection
  pan_axis_tilt_deg: [0, 0]
  tilt_axis_tilt_deg: [0, 0]
  camera_rotation_deg: [0, 0, 0]
  speed: {x_mm_s: 200, y_mm_s: 200, pan_deg_s: 90, tilt_deg_s: 90, turntable_deg_s: 45}
  carriage_mass_kg: 2.0
  head_mass_kg: 0.5
camera:                       # OpenCV pinhole; pixel (0,0) = centre of the top-left pixel
  width: 256
  height: 256
  fx: 400
  fy: 400
  cx: 127.5
  cy: 127.5

# -- devices: every joint, the camera and the lights mapped to a backend.
# Every key names its unit: x/y in mm (`limits_mm`, `velocity_mm_s`, ...), pan/tilt/turntable
# in rad (or deg: `limits_deg`, ...); `scale_per_<unit>` is device units per joint unit;
# `zero_counts` is the device reading at joint zero. `twin:NAME` ports are the simulated
# devices that `lightslab rig check` and the tests start themselves.
devices:
  joints:
    x:
      backend: grbl
      port: twin:grbl
      axis: X
      scale_per_mm: 1.0   # GRBL's wire unit is mm
      limits_mm: [-490, 490]
      travel_mm: [-500, 500]
      tolerance_mm: 0.1
      velocity_mm_s: 200
      acceleration_mm_s2: 800
    y:
      backend: grbl
      port: twin:grbl
      axis: Y
      scale_per_mm: 1.0   # GRBL's wire unit is mm
      limits_mm: [-240, 240]
      travel_mm: [-250, 250]
      tolerance_mm: 0.1
      velocity_mm_s: 200
      acceleration_mm_s2: 800
    pan:
      backend: dynamixel
      port: twin:dynamixel
      baud: 57600
      id: 1
      zero_counts: 2048   # ticks at pan = 0
      scale_per_rad: 651.8986469044033 # ticks per rad (4096 per turn)
      limits_rad: [-1.35, 1.35]
      travel_rad: [-1.3962634, 1.3962634] # +-80 deg
      tolerance_rad: 3.0e-3
      velocity_rad_s: 1.5
      acceleration_rad_s2: 6.0
    tilt:
      backend: dynamixel
      port: twin:dynamixel
      baud: 57600
      id: 2
      zero_counts: 2048
      scale_per_rad: 651.8986469044033
      limits_rad: [-1.0, 1.0]
      travel_rad: [-1.0471976, 1.0471976] # +-60 deg
      tolerance_rad: 3.0e-3
      velocity_rad_s: 1.5
      acceleration_rad_s2: 6.0
    turntable:
      backend: modbus
      port: twin:modbus
      id: 3
      scale_per_rad: 5729.5779513 # counts per rad (0.01 deg per count)
      limits_rad: [-6.9, 6.9]
      travel_rad: [-6.981317, 6.981317] # +-400 deg
      tolerance_rad: 2.0e-3
      velocity_rad_s: 0.785
      acceleration_rad_s2: 3.14
      registers: {target: 0, command: 2, status: 3, actual: 4, alarm_code: 6, model: 10, firmware: 11}
      status_bits: {in_position: 0, alarm: 1, homed: 2, moving: 3, limit: 4}
      commands: {move: 1, home: 2, reset: 4, stop: 8}
  camera:
    backend: opencv
    port: twin:camera
    fps: 30
    exposure_s: 0.01
    gain_db: 0.0
    buffers: 4
  lights:
    key: {backend: modbus, port: twin:modbus, id: 10, coil: 0}
  interlocks:
    door: {backend: modbus, port: twin:modbus, id: 10, input: 0}

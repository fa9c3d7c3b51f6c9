# The demo scan (`make demo`, `lightslab demo`): four orientations of the default scene,
# 8 x 8 camera positions each, 128 x 128 st samples. A sim scan at --time-scale 20 takes
# well under two minutes on two cores. Lengths in mm, angles in degrees (see
# `lightslab recipe schema` for every key).
name: demo
description: Four sides of the default scene on the simulated rig.
uv_samples: [8, 8]          # NU, NV
st_samples: [128, 128]      # NS, NT
turntable_deg: [0, 90, 180, 270]
slab:
  uv_x_mm: [-250, 250]      # carriage travel from home, on the gantry plane
  uv_y_mm: [-125, 125]
  st_size_mm: [250, 250]    # st plane through the object centre
aim: {policy: object_centre, target_mm: [0, 0, 0]}
camera: {exposure_s: 0.01, gain_db: 0}
settle: {dwell_s: 0.0, timeout_s: 30}
reprojection: {filter: area, workers: 2}
order: serpentine
output: "{name}-{id}.lf"    # relative: under the daemon's STATE_DIR/scans
scene: ../scenes/default.yaml

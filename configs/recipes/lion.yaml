# The paper's lion (Levoy & Hanrahan 1996, Table II): four slabs, 32 x 16 camera positions
# each, 256 x 256 st samples: 2048 images. Lengths in mm, angles in degrees.
name: lion
description: Table II of the paper - 4 slabs, 32 x 16 uv, 256 x 256 st.
uv_samples: [32, 16]
st_samples: [256, 256]
turntable_deg: [0, 90, 180, 270]
slab:
  uv_x_mm: [-480, 480]
  uv_y_mm: [-230, 230]
  st_size_mm: [250, 250]
aim: {policy: object_centre, target_mm: [0, 0, 0]}
camera: {exposure_s: 0.01, gain_db: 0}
settle: {dwell_s: 0.05, timeout_s: 30}
reprojection: {filter: area, workers: 2}
order: serpentine
output: "{name}-{id}.lf"
scene: ../scenes/default.yaml

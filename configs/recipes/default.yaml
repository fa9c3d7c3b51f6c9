# Default scan recipe: one slab per turntable orientation (paper: four, 90 degrees apart).
# uv plane = the gantry plane over the carriage travel below (inside the sim rig's soft
# limits, x +-490 mm and y +-240 mm); st plane through the object. Everything else a scan
# needs takes its default (`lightslab recipe schema`).
name: default
uv_samples: [16, 16]
st_samples: [256, 256]
turntable_deg: [0, 90, 180, 270]
slab:
  uv_x_mm: [-480, 480]
  uv_y_mm: [-240, 240]
  st_size_mm: [250, 250]

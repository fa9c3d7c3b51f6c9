# Default scan recipe: one slab per turntable orientation (paper: four, 90 degrees apart).
# uv plane = the gantry plane over the carriage travel below; st plane through the object.
uv_samples: [16, 16]
st_samples: [256, 256]
turntable_deg: [0, 90, 180, 270]
slab:
  uv_x_mm: [-500, 500]
  uv_y_mm: [-250, 250]
  st_size_mm: [250, 250]

# The board of configs/scenes/calibration.yaml: lightslab board --squares 10 7 --square-mm 30 --marker-mm 21
dictionary: DICT_APRILTAG_36h11
squares:
- 10
- 7
square_mm: 30.0
marker_mm: 21.0
px_per_mm: 10.0
origin_px:
- 149.5
- 149.5
margin_mm: 15.0
legacy_pattern: false
corners:
- 9
- 6
image_size_px:
- 3300
- 2400

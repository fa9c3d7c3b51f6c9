# The calibration recipe's scene: the board of configs/boards/sim-board.yaml (30 mm squares,
# large enough for the 256 x 256 sim camera) on the turntable, facing the gantry, evenly lit.
name: calibration
ambient: 0.3
headlight: 0.0
surround: true
platter_z_mm: null
lights:
  - {pos_mm: [0, -700, 300], target_mm: [0, 0, 0], diffuse: 0.7, specular: 0.0}
objects:
  - name: board
    kind: board
    board_yaml: ../boards/sim-board.yaml
    pos_mm: [0, 0, 0]
    specular: 0.0
effects: []

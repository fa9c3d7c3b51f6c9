# A ChArUco calibration board (the calibration layer's BoardSpec) on the turntable, facing
# the gantry, evenly lit. SimRig.board_pose("board") gives T_world_board (mm).
name: board
ambient: 0.3
headlight: 0.0
surround: true
platter_z_mm: null
lights:
  - {pos_mm: [0, -700, 300], target_mm: [0, 0, 0], diffuse: 0.7, specular: 0.0}
objects:
  - name: board
    kind: board
    board: {squares: [10, 7], square_mm: 20, marker_mm: 14, px_per_mm: 10, margin_mm: 15}
    pos_mm: [0, 0, 0]
    specular: 0.0
effects: []

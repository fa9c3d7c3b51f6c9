# The demo's scene: textured primitives on the turntable, lit by two spots on the light
# hub (they rotate with the object, paper fig. 10), black velvet behind.
# Lengths in mm, angles in degrees; object poses are in the turntable frame (origin = the
# object centre on the turntable axis, z up, the gantry at -y).
name: default
background_rgb: [0, 0, 0]
ambient: 0.15
headlight: 0.0
surround: true
platter_z_mm: -90
lights:
  - {pos_mm: [350, -600, 500], target_mm: [0, 0, 0], diffuse: 0.6}
  - {pos_mm: [-400, -500, 300], target_mm: [0, 0, 0], diffuse: 0.35}
objects:
  - name: block
    kind: box
    pos_mm: [-40, 10, -40]
    euler_deg: [0, 0, 20]
    size_mm: [35, 35, 50]
    texture: {kind: checker, cells: 6, rgb1: [0.9, 0.8, 0.2], rgb2: [0.2, 0.1, 0.6]}
  - name: ball
    kind: sphere
    pos_mm: [45, -20, -45]
    size_mm: [45]
    texture: {kind: noise, seed: 3, rgb1: [0.95, 0.4, 0.3], rgb2: [0.1, 0.2, 0.3]}
  - name: column
    kind: cylinder
    pos_mm: [10, 60, 10]
    size_mm: [30, 100]
    texture: {kind: stripes, cells: 12, rgb1: [0.9, 0.9, 0.9], rgb2: [0.3, 0.5, 0.2]}
  - name: card
    kind: card
    pos_mm: [0, 120, 20]
    size_mm: [240, 200]
    texture: {kind: grid, cells: 16, seed: 7, rgb1: [0.95, 0.95, 0.9], rgb2: [0.15, 0.15, 0.2]}
slab:
  st_size_mm: [250, 250]      # st plane through the object centre
effects: []                   # ideal pinhole and kinematic joints

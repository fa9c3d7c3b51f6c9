# The default scene seen through a realistic camera and rig: every effect listed.
# Remove an entry to switch that effect off (an unlisted effect costs nothing).
name: realistic
ambient: 0.15
surround: true
platter_z_mm: -90
lights:
  - {pos_mm: [350, -600, 500], target_mm: [0, 0, 0], diffuse: 0.6}
  - {pos_mm: [-400, -500, 300], target_mm: [0, 0, 0], diffuse: 0.35}
objects:
  - {name: block, kind: box, pos_mm: [-40, 10, -40], euler_deg: [0, 0, 20], size_mm: [35, 35, 50],
     texture: {kind: checker, cells: 6, rgb1: [0.9, 0.8, 0.2], rgb2: [0.2, 0.1, 0.6]}}
  - {name: ball, kind: sphere, pos_mm: [45, -20, -45], size_mm: [45],
     texture: {kind: noise, seed: 3, rgb1: [0.95, 0.4, 0.3], rgb2: [0.1, 0.2, 0.3]}}
  - {name: card, kind: card, pos_mm: [0, 120, 20], size_mm: [240, 200],
     texture: {kind: grid, cells: 16, seed: 7}}
effects:
  - {name: lens_distortion, model: opencv8, coeffs: [-0.12, 0.03, 0.0005, -0.0005, 0, 0, 0, 0],
     supersample: 2}
  - {name: vignetting, cos4: true, k: [-0.1, 0.0, 0.0]}
  - {name: exposure_gain, exposure_s: 0.01, reference_exposure_s: 0.01, gain_db: 0}
  - {name: noise, full_well_e: 8000, read_sigma_dn: 1.5}
  - {name: depth_of_field, aperture_mm: 3.0, focus_mm: 500, samples: 8}
  - {name: motion_blur, exposure_s: 0.01, samples: 3}
  - {name: servo_dynamics, kp_linear: 2000, damping_linear: 60, kp_angular: 20, damping_angular: 0.2}
  - {name: backlash, width: {x: 0.1, y: 0.1, pan: 0.02, tilt: 0.02}}
  - {name: flicker, amplitude: 0.03, frequency_hz: 100}

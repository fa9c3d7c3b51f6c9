# Calibrate the rig with the daemon (same journal and resume as a scan): the board on the
# turntable, a lens set (planned from the rig file's camera as a pinhole guess), the lens
# fit (mrcal), a gantry set planned with the fitted lens, the gantry fit. The output folder
# then holds lens.cameramodel and gantry.yaml for `lightslab daemon --intrinsics --gantry`,
# the raw images and the observation files `lightslab calibrate gantry` reads.
# On the simulated rig: lightslab daemon --rig configs/rigs/sim.yaml --time-scale 20, then
# lightslab scan configs/recipes/calibrate.yaml
kind: calibration
name: calibrate
scene: ../scenes/calibration.yaml # simulated rigs: the board on the turntable
calibration:
  board: ../boards/sim-board.yaml # the board printed by `lightslab board` (board.yaml)
  n_lens_poses: 30
  lens_model: opencv8
  n_gantry_poses: 40
  x_travel_mm: [-400, 400]
  y_travel_mm: [-200, 200]
camera: {exposure_s: 0.01, gain_db: 0}
settle: {dwell_s: 0.05}
output: "{name}-{id}"

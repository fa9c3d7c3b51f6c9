"""lightslab.calibration layer."""

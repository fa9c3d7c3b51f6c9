"""lightslab.viewer layer."""

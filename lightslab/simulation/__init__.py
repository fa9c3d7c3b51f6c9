"""lightslab.simulation layer."""

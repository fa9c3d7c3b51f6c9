"""lightslab.drivers layer."""

"""lightslab.daemon layer."""

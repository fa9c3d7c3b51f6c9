"""lightslab.compression layer."""

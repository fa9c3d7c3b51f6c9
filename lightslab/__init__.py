"""lightslab: acquisition-to-viewing stack for light fields (Levoy & Hanrahan 1996)."""

__version__ = "0.1.0"

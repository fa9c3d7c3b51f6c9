"""The simulation's user error (the lowest module of the package, so every other one may
raise it)."""

from __future__ import annotations

from lightslab.lightfield import LightslabError


class ConfigError(LightslabError, ValueError):
    """A scene, rig or recipe that cannot be used; a file's problems name
    ``file:line:column`` and the field."""

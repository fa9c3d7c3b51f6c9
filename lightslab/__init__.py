"""lightslab: acquisition-to-viewing stack for light fields (Levoy & Hanrahan 1996)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"
__all__ = ["LightslabError", "__version__"]

if TYPE_CHECKING:
    from lightslab.lightfield import LightslabError


def __getattr__(name: str) -> Any:
    # Lazy, so ``import lightslab`` (e.g. for ``__version__``) stays cheap.
    if name == "LightslabError":
        from lightslab.lightfield import LightslabError

        return LightslabError
    raise AttributeError(f"module 'lightslab' has no attribute {name!r}")

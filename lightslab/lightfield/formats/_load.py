"""Choosing the format of a light field on disk: the one module that knows every importer
(the image helpers of :mod:`._images` know none, so the importers build on them without an
import cycle)."""

from __future__ import annotations

from pathlib import Path

from .._lightfield import LightField
from .._store import MANIFEST_NAME, open_lightfield
from ._images import FormatError, ImportPlan
from ._lightpack import plan_lightpack
from ._stanford import plan_stanford


def plan_import(kind: str, src: str | Path) -> ImportPlan:
    """The import plan of ``src`` for ``kind`` ``"stanford"`` (a folder) or ``"lightpack"``
    (a ``.lid`` file)."""
    if kind == "stanford":
        return plan_stanford(src)
    if kind == "lightpack":
        return plan_lightpack(src)
    raise FormatError(f"unknown light field format {kind!r} (stanford or lightpack)")


def load_lightfield(path: str | Path, verify: bool = True, progress: bool = False) -> LightField:
    """Any light field on disk into memory: a store (folder with ``lightfield.json``), a
    lightpack ``.lid`` file, or a Stanford archive folder; chosen by what ``path`` is."""
    p = Path(path)
    if p.is_dir() and (p / MANIFEST_NAME).is_file():
        return open_lightfield(p, verify=verify)
    if p.is_file() and p.suffix.lower() == ".lid":
        return plan_import("lightpack", p).to_lightfield(progress=progress)
    if p.is_dir():
        return plan_import("stanford", p).to_lightfield(progress=progress)
    if not p.exists():
        raise FormatError(f"{p}: no such light field (store folder, .lid file or Stanford folder)")
    raise FormatError(f"{p}: not a light field store, .lid file or Stanford archive folder")

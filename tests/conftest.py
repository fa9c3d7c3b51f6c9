"""Shared fixtures. Real datasets come from ../shared/datasets (or $LIGHTSLAB_DATA)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

REPO = Path(__file__).resolve().parents[1]


def _datasets_dir() -> Path:
    env = os.environ.get("LIGHTSLAB_DATA")
    return Path(env) if env else REPO.parent / "shared" / "datasets"


@pytest.fixture(scope="session")
def datasets_dir() -> Path:
    """The real datasets; a missing folder fails the test loudly (never a skip)."""
    d = _datasets_dir()
    if not d.is_dir():
        pytest.fail(f"real datasets not found at {d} (set LIGHTSLAB_DATA)", pytrace=False)
    return d


@pytest.fixture(scope="session")
def lego_dir(datasets_dir: Path) -> Path:
    d = datasets_dir / "lego-knights-17x17"
    if not d.is_dir():
        pytest.fail(f"Lego Knights not found at {d}", pytrace=False)
    return d


@pytest.fixture(scope="session")
def dragon_lid(datasets_dir: Path) -> Path:
    p = datasets_dir / "lightpack-dragon-4slab" / "unit4.lid"
    if not p.is_file():
        pytest.fail(f"lightpack dragon not found at {p}", pytrace=False)
    return p

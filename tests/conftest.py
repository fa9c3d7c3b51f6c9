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


# -- the numerical-stability suite's table (tests/_stability.py) ------------------------------
import _stability  # noqa: E402
from _stability import record_error  # noqa: E402, F401  (the fixture)


def pytest_addoption(parser: pytest.Parser) -> None:
    _stability.addoption(parser)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]):  # type: ignore[no-untyped-def]
    outcome = yield
    _stability.makereport(item, outcome.get_result())


def pytest_terminal_summary(terminalreporter, exitstatus, config) -> None:  # type: ignore[no-untyped-def]
    _stability.terminal_summary(terminalreporter, config)

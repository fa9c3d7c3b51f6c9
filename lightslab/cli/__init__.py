"""The operator CLI, ``lightslab``. Each command group lives in its own module and
registers itself on the shared Typer app."""

from __future__ import annotations

import typer

from . import _demo, _formats, _render

app = typer.Typer(
    name="lightslab",
    help="Light field acquisition, compression and viewing (Levoy & Hanrahan 1996).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_show_locals=False,
)

for _module in (_formats, _render, _demo):
    _module.register(app)


def _register_optional() -> None:
    """Command groups of the upper layers; each module registers its own commands."""
    import importlib

    for name in ("_compress", "_sim", "_rig", "_calibrate"):
        try:
            module = importlib.import_module(f"{__name__}.{name}")
        except ModuleNotFoundError as exc:
            if exc.name != f"{__name__}.{name}":
                raise
            continue
        module.register(app)


_register_optional()


def main() -> None:
    app()

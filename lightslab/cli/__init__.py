"""The operator CLI, ``lightslab``. Each command group lives in its own module and
registers itself on the shared Typer app."""

from __future__ import annotations

import typer

from . import _calibrate, _compress, _daemon, _demo, _formats, _render, _report, _rig, _sim, _view

app = typer.Typer(
    name="lightslab",
    help="Light field acquisition, compression and viewing (Levoy & Hanrahan 1996).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_show_locals=False,
)

# _sim before _rig: `sim twin` attaches to the `sim` group.
for _module in (_formats, _render, _compress, _sim, _rig, _calibrate, _demo, _daemon, _view, _report):
    _module.register(app)


def main() -> None:
    app()

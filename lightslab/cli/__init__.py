"""The operator CLI, ``lightslab``.

Each command group lives in its own module ``_<group>.py`` and adds its commands and
sub-groups to the app in ``register(app)``; a sub-group is a Typer object created in the
module that owns it (``sim`` in ``_sim``, which also adds the ``sim twin`` command defined
in ``_rig``), so the order below does not matter. The root group
(:class:`~lightslab.cli._usage.LightslabGroup`) gives every command the same help layout,
``-h``, one-line errors and Ctrl-C handling.
"""

from __future__ import annotations

import importlib.metadata
from typing import Annotated

import typer

from . import _calibrate, _compress, _daemon, _demo, _depth, _formats, _render, _report, _rig, _sim, _view
from ._usage import (
    CONTEXT_SETTINGS,
    EXIT_INTERRUPTED,
    LightslabGroup,
    exit_now,
    install_interrupt_watchdog,
    report_interrupted,
)

app = typer.Typer(
    name="lightslab",
    cls=LightslabGroup,
    context_settings=CONTEXT_SETTINGS,
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_show_locals=False,
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"lightslab {importlib.metadata.version('lightslab')}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[bool, typer.Option(
        "--version", callback=_version, is_eager=True,
        help="Print the installed lightslab version and exit.")] = False,
) -> None:
    """Light field acquisition, compression and viewing (Levoy & Hanrahan 1996).

    Example:
    lightslab demo --out out/demo
    """


for _module in (_formats, _render, _compress, _depth, _sim, _rig, _calibrate, _demo, _daemon, _view, _report):
    _module.register(app)


def main() -> None:
    """The console entry point: Ctrl-C ends any command within a second (exit 130)."""
    install_interrupt_watchdog()
    try:
        app()
    except SystemExit as exc:
        if exc.code == EXIT_INTERRUPTED:  # unwound already (partial outputs removed):
            report_interrupted()  # (once; a command may have ended with Exit(130) itself)
            exit_now(EXIT_INTERRUPTED)  # skip the interpreter's slow teardown
        raise

"""Bad input becomes one clear line and exit status 2; anything else is a bug.

``user_errors`` catches :class:`~lightslab.lightfield.LightslabError` (every error a user
can cause: bad files, options, devices) and ``OSError`` (a path that cannot be read or
written, said in words: ``x: no such file or directory``). Typer/click's own exceptions
(usage errors, ``typer.Exit``, Ctrl-C's ``Abort``) pass through to click. Any other
exception is a bug: one line says so, then Python prints its traceback.
"""

from __future__ import annotations

import contextlib
import errno
import os
from collections.abc import Iterator

import click
import typer
from rich.console import Console
from rich.markup import escape

from lightslab.lightfield import LightslabError

err_console = Console(stderr=True, soft_wrap=True)  # one line per error, never wrapped

#: Typer's (it vendors click) and click's own exceptions: usage errors, exits, Ctrl-C.
_PASS_THROUGH: tuple[type[BaseException], ...] = (
    typer.Exit, typer.Abort, typer.TyperException,
    click.exceptions.ClickException, click.exceptions.Exit, click.exceptions.Abort)


def describe_os_error(exc: OSError) -> str:
    """One line for an ``OSError``: ``PATH: what is wrong`` in words (no ``[Errno n]``)."""
    if exc.strerror is None or exc.errno is None:
        return str(exc)  # raised with a message of its own
    what = os.strerror(exc.errno) if exc.errno in errno.errorcode else exc.strerror
    what = what[:1].lower() + what[1:]
    if exc.filename is None:
        return what
    where = os.fsdecode(exc.filename)
    if exc.filename2 is not None:
        where += f" -> {os.fsdecode(exc.filename2)}"
    return f"{where}: {what}"


def describe(exc: BaseException) -> str:
    """The one-line message of a user error."""
    if isinstance(exc, OSError) and not isinstance(exc, LightslabError):
        return describe_os_error(exc)
    return " ".join(str(exc).split("\n")) or type(exc).__name__


@contextlib.contextmanager
def user_errors() -> Iterator[None]:
    """Run a command body: user errors print ``error: <one line>`` and exit 2; click's
    own exceptions pass through; anything else prints a line saying it is a bug and
    re-raises (traceback)."""
    try:
        yield
    except _PASS_THROUGH:
        raise
    except (LightslabError, OSError) as exc:
        err_console.print(f"[bold red]error:[/] {escape(describe(exc))}")
        raise typer.Exit(2) from exc
    except Exception as exc:
        err_console.print(f"[bold red]internal error (a bug): please report it[/] "
                          f"({type(exc).__name__}; the traceback follows)")
        raise

"""Turn library errors into one clear line and a non-zero exit, never a traceback."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import typer
from rich.console import Console

err_console = Console(stderr=True, soft_wrap=True)  # one line per error, never wrapped


@contextlib.contextmanager
def user_errors() -> Iterator[None]:
    try:
        yield
    except (ValueError, FileNotFoundError, FileExistsError, OSError, KeyError) as exc:
        err_console.print(f"[bold red]error:[/] {exc}")
        raise typer.Exit(2) from exc

"""How every ``lightslab`` command reads and behaves, in one place.

- Help: docstrings and option help are joined into paragraphs (a line break in the source
  never cuts a sentence), double backticks dropped, flags shown without a ``<bool>`` type,
  arguments in the usage line as ``NAME`` (``[NAME]`` when optional), and a docstring's
  closing ``Example:`` paragraph moved to the very end of the help. ``-h`` is ``--help``.
- Errors: a usage error (an unknown option, a value out of an option's range) is one line
  on stderr, exit status 2, like the library's errors (``user_errors``).
- Ctrl-C: one line, ``interrupted``, exit status 130, within a second even inside a long
  native call (see :func:`install_interrupt_watchdog`); an output being written is removed,
  never left looking whole (see :func:`staged_output`).

The root group (:class:`LightslabGroup`) applies this to every command and group in its
tree when it is built, whichever module defined them.
"""

from __future__ import annotations

import contextlib
import inspect
import os
import re
import shutil
import signal
import sys
import threading
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import typer
from rich.console import Console
from rich.markup import escape
from typer._click.exceptions import ClickException, NoArgsIsHelpError  # typer exports neither
from typer.core import TyperArgument, TyperCommand, TyperGroup, TyperOption

from lightslab.lightfield import LightslabError

_err = Console(stderr=True, soft_wrap=True)  # one line per message, never wrapped
EXIT_INTERRUPTED = 130  # 128 + SIGINT, what shells report for Ctrl-C
HELP_OPTION_NAMES = ["-h", "--help"]
CONTEXT_SETTINGS: dict[str, Any] = {"help_option_names": HELP_OPTION_NAMES}


class CliUsageError(LightslabError, ValueError):
    """Bad input a command finds itself (an output in the way, options that do not go
    together), worded with the flags as the user typed them."""


# -- help text --------------------------------------------------------------------------------
_EXAMPLE_RE = re.compile(r"^Examples?:", re.IGNORECASE)
_BACKTICKS_RE = re.compile(r"``(.+?)``|`([^`\n]+)`", re.DOTALL)


def _is_literal(paragraph: str) -> bool:
    """Indented lines (after the dedent) are a literal block: kept line by line."""
    lines = paragraph.splitlines()
    return bool(lines) and all(ln.startswith((" ", "\t")) for ln in lines)


def _plain(text: str) -> str:
    """Drop reST backticks: ``twin:NAME`` reads as twin:NAME."""
    return _BACKTICKS_RE.sub(lambda m: m.group(1) or m.group(2), text)


def split_help(doc: str | None) -> tuple[list[str], list[str]]:
    """A docstring as (paragraphs of prose, the closing Example paragraphs).

    Prose paragraphs are joined onto one line each; a paragraph starting ``Example:`` and
    everything after it is the example, kept line by line (one command a line)."""
    text = inspect.cleandoc(doc or "").partition("\f")[0]
    body: list[str] = []
    example: list[str] = []
    for para in re.split(r"\n\s*\n", text):
        if not para.strip():
            continue
        if example or _EXAMPLE_RE.match(para):
            lines = [ln.strip() for ln in para.splitlines() if ln.strip()]
            example.append("\n".join(_plain(ln) for ln in lines))
        elif _is_literal(para):
            body.append(_plain(para))
        else:
            body.append(" ".join(_plain(para).split()))
    return body, example


def _rich_safe(text: str) -> str:
    # typer renders help as Rich markup: "[default]" or "[bold]" would vanish
    return escape(text)


def polish_param_help(text: str | None) -> str | None:
    if text is None:
        return None
    return _rich_safe(" ".join(_plain(text).split()))


def _polish(cmd: Any) -> None:
    """Rewrite one command's (or group's) help in place; idempotent."""
    if getattr(cmd, "_lightslab_polished", False):
        return
    body, example = split_help(cmd.help)
    cmd.help = _rich_safe("\n\n".join(body)) if body else cmd.help
    if example and not cmd.epilog:
        cmd.epilog = _rich_safe("\n\n".join(example))
    for param in cmd.params:
        if type(param) is TyperArgument:
            param.__class__ = LightslabArgument  # same layout: a subclass adding methods only
        elif type(param) is TyperOption:
            param.__class__ = LightslabOption
        if isinstance(param, TyperOption | TyperArgument):
            param.help = polish_param_help(param.help)
        if isinstance(param, TyperOption) and param.is_flag and param.metavar is None:
            param.metavar = ""  # a flag takes no value: no "<bool>" beside it
        desc = getattr(param, "type_descriptor", None)
        if param.metavar is None and desc is not None and desc.is_ranged:
            param.metavar = f"<{desc.ranged_type_name}>"  # not "<int range>": the range follows
    cmd._lightslab_polished = True


def _help_option(opt: Any) -> Any:
    if opt is not None:
        opt.metavar = ""  # a flag: no "<bool>" beside it
        opt.help = "Show this help and exit."
    return opt


def _usage_pieces(pieces: list[str]) -> list[str]:
    """Arguments as NAME (required) or [NAME], not typer's {NAME}."""
    out = []
    for piece in pieces:
        m = re.fullmatch(r"\{(.+)\}(\.\.\.)?", piece)
        out.append(m.group(1) + (m.group(2) or "") if m else piece)
    return out


def _type_label(label: str) -> str:
    """``<list[Path]>`` -> ``<path>``: the argument's name (``images...``) or the option's
    help (repeatable) says there may be several."""
    m = re.fullmatch(r"<list\[(.+)\]>", label)
    return f"<{m.group(1).lower()}>" if m else label


class LightslabArgument(TyperArgument):
    """A command's argument (set by :func:`adopt_tree`): list types shown as their items'."""

    __slots__ = ()

    def display_type(self, ctx: typer.Context) -> str:
        return _type_label(super().display_type(ctx))


class LightslabOption(TyperOption):
    """A command's option (set by :func:`adopt_tree`): list types shown as their items'."""

    __slots__ = ()

    def display_type(self, ctx: typer.Context) -> str:
        return _type_label(super().display_type(ctx))


class LightslabCommand(TyperCommand):
    """Every ``lightslab`` command (set by :class:`LightslabGroup` on its tree): ``-h``, a
    help option without ``<bool>``, argument names without braces in the usage line."""

    __slots__ = ()  # no layout of its own: a command built by Typer can become one

    def get_help_option(self, ctx: typer.Context) -> Any:
        return _help_option(super().get_help_option(ctx))

    def collect_usage_pieces(self, ctx: typer.Context) -> list[str]:
        return _usage_pieces(super().collect_usage_pieces(ctx))


class LightslabGroup(TyperGroup):
    """The root ``lightslab`` group (and, once built, every group under it).

    Building it polishes every command and group in the tree (see the module docstring);
    running it prints a usage error as one line and Ctrl-C as ``interrupted``."""

    __slots__ = ()

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        adopt_tree(self)

    def get_help_option(self, ctx: typer.Context) -> Any:
        return _help_option(super().get_help_option(ctx))

    def collect_usage_pieces(self, ctx: typer.Context) -> list[str]:
        return _usage_pieces(super().collect_usage_pieces(ctx))

    def invoke(self, ctx: typer.Context) -> Any:
        try:
            return super().invoke(ctx)
        except KeyboardInterrupt:
            report_interrupted()
            raise typer.Exit(EXIT_INTERRUPTED) from None

    def main(self, args: Sequence[str] | None = None, prog_name: str | None = None,
             complete_var: str | None = None, standalone_mode: bool = True,
             **extra: Any) -> Any:
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, False, **extra)
        try:
            rv = super().main(args, prog_name, complete_var, False, **extra)
        except NoArgsIsHelpError:  # the help is printed already
            sys.exit(2)
        except ClickException as exc:
            sys.exit(print_usage_error(exc))
        except typer.Abort:  # end of input at a prompt
            _err.print("aborted", highlight=False)
            sys.exit(1)
        sys.exit(rv if isinstance(rv, int) else 0)


def adopt_tree(group: TyperGroup) -> None:
    """Make every command under ``group`` a :class:`LightslabCommand` (groups a
    :class:`LightslabGroup`) and polish its help. The modules build their commands with
    plain Typer; this is the one place their help and behaviour are made alike."""
    for cmd in list(group.commands.values()):
        if isinstance(cmd, TyperGroup):
            if not isinstance(cmd, LightslabGroup):
                cmd.__class__ = LightslabGroup  # same layout: a subclass adding methods only
            adopt_tree(cmd)
        elif isinstance(cmd, TyperCommand) and not isinstance(cmd, LightslabCommand):
            cmd.__class__ = LightslabCommand
        _polish(cmd)
    _polish(group)


def print_usage_error(exc: ClickException) -> int:
    """One line: ``error: lightslab orbit: Invalid value for '--fps': ... (-h for help)``."""
    ctx = getattr(exc, "ctx", None)
    where = f"{ctx.command_path}: " if ctx is not None else ""
    hint = f" ({ctx.command_path} -h for help)" if ctx is not None else ""
    message = " ".join(exc.format_message().split())
    _err.print(f"[bold red]error:[/] {escape(where + message + hint)}", highlight=False)
    return exc.exit_code


# -- Ctrl-C -----------------------------------------------------------------------------------
_staged: set[Path] = set()  # outputs being written under a temporary name
_staged_lock = threading.Lock()
_interrupt_reported = threading.Event()
_hard_exit_allowed = threading.Event()
_hard_exit_allowed.set()


def report_interrupted() -> None:
    """Print ``interrupted`` once (the main thread and the watchdog may both get here)."""
    if not _interrupt_reported.is_set():
        _interrupt_reported.set()
        _err.print("interrupted", highlight=False)


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        path.unlink(missing_ok=True)


def staged_name(path: Path) -> Path:
    """A hidden sibling of ``path`` with its suffix (writers pick the format from it)."""
    return path.with_name(f".{path.stem}.partial-{os.getpid()}{path.suffix}")


@contextlib.contextmanager
def staged_output(path: Path, *, overwrite: bool = True) -> Iterator[Path]:
    """Write ``path`` through a temporary name: yields the name to write to; renames it to
    ``path`` when the block ends normally, removes it when the block raises or is
    interrupted (Ctrl-C), so an interrupted command leaves nothing that looks whole.
    A folder output replaces an existing ``path`` only with ``overwrite``."""
    tmp = staged_name(path)
    _remove(tmp)  # a leftover of a process killed outright (kill -9)
    with _staged_lock:
        _staged.add(tmp)
    try:
        yield tmp
        if tmp.is_dir() and path.exists():
            if not overwrite:
                raise CliUsageError(f"{path} exists (add --overwrite to replace it)")
            _remove(path)
        if tmp.exists():
            os.replace(tmp, path)
    finally:
        with _staged_lock:
            _staged.discard(tmp)
        if tmp.exists():
            _remove(tmp)


@contextlib.contextmanager
def staged_into(folder: Path, *, overwrite: bool) -> Iterator[Path]:
    """Write files into the existing ``folder`` through a hidden sibling: yields the folder
    to write to; when the block ends normally its files are moved into ``folder`` (each by
    one rename, replacing a file of the same name only with ``overwrite``; a clash without
    it is refused before anything moves), and when it raises or is interrupted nothing in
    ``folder`` has changed. Files already in ``folder`` that the block did not write stay."""
    with staged_output(staged_name(folder)) as tmp:
        tmp.mkdir(parents=True, exist_ok=True)
        yield tmp
        files = sorted(p.relative_to(tmp) for p in tmp.rglob("*") if not p.is_dir())
        clash = [f for f in files if (folder / f).exists()]
        if clash and not overwrite:
            raise CliUsageError(f"{folder / clash[0]} exists (add --overwrite to replace "
                                f"{'it' if len(clash) == 1 else f'it and {len(clash) - 1} more'})")
        for f in files:
            (folder / f).parent.mkdir(parents=True, exist_ok=True)
            os.replace(tmp / f, folder / f)
        _remove(tmp)  # emptied; staged_output must not rename it onto its own name


@contextlib.contextmanager
def graceful_interrupt() -> Iterator[None]:
    """For commands that shut down in their own time on Ctrl-C (servers that close a rig
    or their clients): the watchdog does not end the process under them."""
    _hard_exit_allowed.clear()
    try:
        yield
    finally:
        _hard_exit_allowed.set()


def exit_now(code: int) -> None:
    """End the process now: flush stdout and stderr, then skip the interpreter's teardown
    (joining worker threads, collecting every module), which takes seconds after numba,
    zarr and dask have loaded."""
    with contextlib.suppress(Exception):
        sys.stdout.flush()
        sys.stderr.flush()
    os._exit(code)


def install_interrupt_watchdog(grace_s: float = 0.5) -> None:
    """Make Ctrl-C end the process within a second, even inside a long native call.

    Python acts on SIGINT only between bytecodes, so a numba kernel, an image encoder or a
    k-means step in C can hold it off for many seconds, and worker threads still running
    hold the interpreter's exit after it. The C-level handler writes the signal number to a
    wakeup pipe at once; a watchdog thread reading it gives the main thread ``grace_s`` to
    unwind (its ``finally`` blocks remove partial outputs; it prints ``interrupted`` and
    exits 130), then removes the staged outputs (:func:`staged_output`) itself, prints
    ``interrupted`` and ends the process with status 130. Call once, from the main thread,
    in the console entry point only (never under a test runner: it ends the process).
    """
    if threading.current_thread() is not threading.main_thread():
        return
    read_fd, write_fd = os.pipe()
    os.set_blocking(write_fd, False)
    try:
        signal.set_wakeup_fd(write_fd, warn_on_full_buffer=False)
    except ValueError:  # not the main thread of the main interpreter
        os.close(read_fd)
        os.close(write_fd)
        return

    def hard_exit() -> None:
        with _staged_lock:
            leftovers = list(_staged)
        for p in leftovers:
            _remove(p)
        report_interrupted()
        exit_now(EXIT_INTERRUPTED)

    def watch() -> None:
        interrupts = 0
        while True:
            try:
                data = os.read(read_fd, 64)
            except OSError:
                return
            if not data:
                return
            n = data.count(signal.SIGINT)
            if not n:
                continue  # another signal with a Python handler (SIGTERM): not ours
            interrupts += n
            if interrupts >= 2:  # Ctrl-C twice: now, whatever the command
                hard_exit()
            if not _hard_exit_allowed.wait(0):
                continue
            timer = threading.Timer(grace_s, lambda: _hard_exit_allowed.is_set() and hard_exit())
            timer.daemon = True
            timer.start()

    threading.Thread(target=watch, name="lightslab-interrupt-watchdog", daemon=True).start()


# -- output checks, before any work -----------------------------------------------------------
def _nearest_existing(path: Path) -> Path:
    p = path.absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def check_output(path: Path, flag: str = "--out", *, overwrite: bool = True,
                 folder: bool = False, suffixes: Sequence[str] = ()) -> None:
    """Refuse an output before any work is done: a wrong suffix, a folder where a file is
    wanted (or the reverse), an existing output without ``--overwrite``, a path under a
    file, or a folder that cannot be written."""
    if suffixes and path.suffix.lower() not in suffixes:
        raise CliUsageError(f"{flag} {path}: the name must end in {' or '.join(suffixes)}")
    if path.exists():
        if folder and not path.is_dir():
            raise CliUsageError(f"{flag} {path} is a file; a folder is written there")
        if not folder and path.is_dir():
            raise CliUsageError(f"{flag} {path} is a folder; give a file name")
        if not overwrite:
            raise CliUsageError(f"{flag} {path} exists (add --overwrite to replace it)")
    anchor = _nearest_existing(path.parent)
    if not anchor.is_dir():
        raise CliUsageError(f"{flag} {path}: {anchor} is a file, not a folder")
    if not os.access(anchor, os.W_OK | os.X_OK):
        raise CliUsageError(f"{flag} {path}: no permission to write in {anchor}")


def check_input(path: Path, what: str, flag: str | None = None) -> None:
    """A missing input, named with its flag (or as the argument it is)."""
    if not path.exists():
        where = f"{flag} {path}" if flag else str(path)
        raise CliUsageError(f"{where}: no such {what}")

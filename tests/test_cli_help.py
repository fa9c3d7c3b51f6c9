"""Every command's ``--help``, rendered at 80 and 200 columns: paragraphs wrapped by the
terminal width only (never by a line break in the source), no reST backticks, no
``<bool>`` / ``<list[...]>`` / ``{NAME}`` metavars, no option name or word cut with an
ellipsis, every option described, and an ``Example:`` paragraph at the very end."""

from __future__ import annotations

import importlib.metadata
import itertools
import re
from collections.abc import Iterator
from typing import Any

import pytest
import typer
from typer.core import TyperArgument, TyperGroup, TyperOption
from typer.testing import CliRunner

from lightslab.cli import _usage, app

runner = CliRunner()


def _walk(cmd: Any, path: list[str]) -> Iterator[tuple[list[str], Any]]:
    yield path, cmd
    if isinstance(cmd, TyperGroup):
        for name, sub in cmd.commands.items():
            yield from _walk(sub, [*path, name])


COMMANDS = list(_walk(typer.main.get_command(app), []))


def _id(path: list[str]) -> str:
    return " ".join(path) or "lightslab"


def _help(path: list[str], columns: int) -> str:
    r = runner.invoke(app, [*path, "--help"], env={"COLUMNS": str(columns)},
                      prog_name="lightslab")
    assert r.exit_code == 0, r.output
    return r.output


def _description(out: str) -> list[list[str]]:
    """The paragraphs (as lines) between the usage line and the first panel."""
    lines = out.splitlines()
    start = next(i for i, ln in enumerate(lines) if ln.strip().startswith("Usage:")) + 1
    paras: list[list[str]] = [[]]
    for ln in lines[start:]:
        if ln.lstrip().startswith(("╭", "Example")):
            break
        if ln.strip():
            paras[-1].append(ln.rstrip())
        elif paras[-1]:
            paras.append([])
    return [p for p in paras if p]


def test_every_command_is_listed() -> None:
    names = {_id(p) for p, _ in COMMANDS}
    # groups registered by other modules attach whatever the import order
    assert {"sim twin", "sim render-slab", "rig check", "recipe schema", "orbit"} <= names


@pytest.mark.parametrize("columns", [80, 200])
@pytest.mark.parametrize(("path", "cmd"), COMMANDS, ids=[_id(p) for p, _ in COMMANDS])
def test_help_reads_as_paragraphs(path: list[str], cmd: Any, columns: int) -> None:
    out = _help(path, columns)
    where = f"`{_id(path)} --help` at {columns} columns"
    assert "`" not in out, f"{where}: backticks"
    for bad in ("<bool>", "<list[", "<int range>", "<float range>", "…"):
        assert bad not in out, f"{where}: {bad!r} in\n{out}"
    usage = next(ln for ln in out.splitlines() if "Usage:" in ln)
    assert not re.search(r"\{[\w.|-]+\}", usage), f"{where}: braces in {usage!r}"

    # a line of a paragraph ends only where the next word would not have fitted
    for para in _description(out):
        for a, b in itertools.pairwise(para):
            assert len(a) + 1 + len(b.split()[0]) > columns - 1, (
                f"{where}: a line break cuts the sentence after {a.strip()!r}")
    # ... and the paragraphs are the docstring's, joined
    flat = " ".join(out.split())
    body, _ = _usage.split_help(cmd.help)
    for para in body:
        assert " ".join(para.split()) in flat.replace("\\", ""), f"{where}: lost {para!r}"

    # the last thing printed is the example: "Example:" then command lines
    tail = [ln.strip() for ln in out.splitlines() if ln.strip()]
    k = max((i for i, ln in enumerate(tail) if ln.startswith("Example")), default=-1)
    assert k >= 0, f"{where}: no Example: paragraph"
    examples = tail[k + 1:] or [tail[k].partition(":")[2].strip()]
    assert examples and all(ln.startswith("lightslab") for ln in examples), (
        f"{where}: the help does not end with example commands: {tail[k:]}")

    # every option and argument is described, and named in full (not "--train-fracti…")
    ctx = typer.Context(cmd, info_name=path[-1] if path else "lightslab")
    for param in cmd.get_params(ctx):
        if not isinstance(param, TyperOption | TyperArgument) or param.hidden:
            continue
        assert (param.help or "").strip(), f"{where}: {param.name} has no description"
        for opt in param.opts + param.secondary_opts:
            if opt.startswith("--"):
                assert re.search(re.escape(opt) + r"(?![\w-])", out), f"{where}: {opt} cut"


def test_short_help_flag_and_version() -> None:
    assert _help(["orbit"], 100) == runner.invoke(
        app, ["orbit", "-h"], env={"COLUMNS": "100"}, prog_name="lightslab").output
    r = runner.invoke(app, ["--version"])
    assert r.exit_code == 0
    assert r.output.strip() == f"lightslab {importlib.metadata.version('lightslab')}"


def test_split_help_joins_lines_and_keeps_the_example_last() -> None:
    body, example = _usage.split_help("""Start one twin. Prints its
    path, then ``twin:NAME``
    serves.

    Second paragraph
    over two lines.

    Example:
    lightslab sim twin grbl
    lightslab sim twin modbus --tcp 127.0.0.1:5020
    """)
    assert body == ["Start one twin. Prints its path, then twin:NAME serves.",
                    "Second paragraph over two lines."]
    assert example == ["Example:\nlightslab sim twin grbl\n"
                       "lightslab sim twin modbus --tcp 127.0.0.1:5020"]


def test_usage_errors_are_one_line() -> None:
    r = runner.invoke(app, ["orbit", "x.lf", "--out", "o.gif", "--frames", "many"])
    assert r.exit_code == 2
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and "--frames" in lines[0] and "lightslab orbit" in lines[0], lines
    r = runner.invoke(app, ["orbt"])
    assert r.exit_code == 2
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and "orbit" in lines[0], lines  # "did you mean 'orbit'?"


def test_groups_register_in_any_order() -> None:
    """No hidden import order: the modules' register() in reverse builds the same tree."""
    import lightslab.cli as cli

    modules = [getattr(cli, n) for n in dir(cli) if n.startswith("_") and
               hasattr(getattr(cli, n), "register")]
    assert len(modules) >= 10
    reverse = typer.Typer(cls=_usage.LightslabGroup)
    for module in reversed(modules):
        module.register(reverse)
    names = sorted(_id(p) for p, _ in _walk(typer.main.get_command(reverse), []))
    assert names == sorted(_id(p) for p, _ in COMMANDS)

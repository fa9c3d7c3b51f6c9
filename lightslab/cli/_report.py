"""`lightslab report`: what accuracy costs in time, measured on this machine.

Runs every benchmark of the source checkout's ``benchmarks/`` as a subprocess (each writes
its JSON into ``--out``), with a progress display over the steps, then collates them with
``benchmarks/report.py`` into ``report.md`` and a self-contained ``report.html``. A
benchmark that fails is listed in the report with its last error line; the rest still run.
The benchmarks are not part of the installed package, so the command needs a checkout.
"""

from __future__ import annotations

import datetime as dt
import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from ._errors import user_errors
from ._usage import CliUsageError, check_output, staged_output

console = Console()


@dataclass(frozen=True)
class Step:
    name: str  # benchmarks/NAME.py, writing NAME.json
    quick: list[str] | None  # arguments under --quick; None: not run under --quick
    full: list[str]


#: In order: quick sweeps first, so a failing long one leaves the others measured.
STEPS: tuple[Step, ...] = (
    Step("render", ["--quick"], []),
    Step("sim", ["--quick"], []),
    Step("calibration", ["--sim", "--quick"], ["--sim"]),
    Step("report_scan", ["--quick"], []),
    Step("report_compression", ["--quick"], []),
    Step("drivers", ["--n", "50"], []),
    Step("depth", ["--quick", "--sim"], ["--sim"]),
    # headless Chromium on SwiftShader takes over ten minutes on two loaded cores even with
    # --quick: the full run only (under --quick an earlier run's viewer.json is collated)
    Step("viewer", None, []),
    # the rate-distortion benchmark against the peers (and its speeds of every file) takes
    # many minutes even with its own --quick: the full run only; --quick has the .lfz
    # layouts' render times from report_compression. Its plots go beside the report. Every
    # test set takes hours; the report runs Lego as shipped, the dragon and the sim field
    # (`benchmarks/compression.py` alone runs them all).
    Step("compression", None, ["--sets", "lego17,dragon,sim"]),
    Step("compression_views", None, []),
    Step("scan", None, []),
)


def find_benchmarks() -> Path | None:
    """The checkout's ``benchmarks/`` beside the package, if this is a source checkout."""
    root = Path(__file__).resolve().parents[2]
    d = root / "benchmarks"
    return d if (d / "report.py").is_file() else None


def _last_line(*texts: str) -> str:
    for text in texts:
        lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
        if lines:
            return lines[-1][:300]
    return "(no output)"


def run_step(step: Step, bench: Path, out: Path, quick: bool, timeout_s: float,
             env: dict[str, str]) -> dict[str, Any]:
    args = step.quick if quick else step.full
    assert args is not None
    json_path = out / f"{step.name}.json"
    json_path.unlink(missing_ok=True)  # a stale file must not stand in for a failed run
    extra = ["--plot", str(out / "compression_rd.png")] if step.name == "compression" else []
    cmd = [sys.executable, str(bench / f"{step.name}.py"), "--json", str(json_path), *args,
           *extra]
    logs = out / "logs"
    logs.mkdir(exist_ok=True)
    t0 = time.perf_counter()
    try:
        p = subprocess.run(cmd, cwd=bench.parent, env=env, capture_output=True, text=True,
                           timeout=timeout_s, check=False)
        rc, so, se = p.returncode, p.stdout, p.stderr
    except subprocess.TimeoutExpired as exc:
        def text(b: Any) -> str:
            return b.decode(errors="replace") if isinstance(b, bytes) else (b or "")

        rc, so, se = 124, text(exc.stdout), text(exc.stderr) + f"\ntimed out after {timeout_s:g} s"
    wall = time.perf_counter() - t0
    (logs / f"{step.name}.out").write_text(so)
    (logs / f"{step.name}.err").write_text(se)
    if rc == 0 and not json_path.is_file():
        rc, se = 1, se + "\nexited 0 but wrote no JSON"
    rel = " ".join(["python", f"benchmarks/{step.name}.py", "--json", f"{step.name}.json",
                    *args, *(["--plot", "compression_rd.png"] if extra else [])])
    return {"name": step.name, "rc": rc, "wall_s": round(wall, 1), "command": rel,
            "last_stderr": "" if rc == 0 else _last_line(se, so)}


def register(app: typer.Typer) -> None:
    app.command("report")(report_cmd)


def report_cmd(
    out: Annotated[Path, typer.Option(
        "--out", "-o", help="Folder for the JSON, report.md and report.html.")],
    quick: Annotated[bool, typer.Option(
        "--quick", help="Reduced sweeps: a few minutes in all.")] = False,
    only: Annotated[str, typer.Option(
        "--only", metavar="NAME,...", help="Benchmarks to run, comma-separated (default: all).")
    ] = "",
    timeout: Annotated[float, typer.Option(
        "--timeout", help="Seconds per benchmark before it is stopped.")] = 3600.0,
) -> None:
    """Run the benchmarks on this machine and write what accuracy costs in time: a table
    and a plot per knob with its Pareto front (report.md, report.html).

    Exits 1 when a benchmark failed (the report, listing it, is written all the same).

    Example:
    lightslab report --quick --only render,sim --out report
    """
    with user_errors():
        check_output(out, "--out", folder=True)
        if not timeout > 0:
            raise CliUsageError(f"--timeout must be > 0 s, got {timeout:g}")
    bench = find_benchmarks()
    if bench is None:
        console.print("[red]lightslab report runs from a source checkout: no benchmarks/ "
                      "folder beside the installed package[/]")
        raise typer.Exit(2)
    names = {n.strip() for n in only.split(",") if n.strip()}
    known = {s.name for s in STEPS}
    if names - known:
        console.print(f"[red]unknown benchmarks {sorted(names - known)}; "
                      f"choose from {', '.join(sorted(known))}[/]")
        raise typer.Exit(2)
    steps = [s for s in STEPS if (not names or s.name in names)
             and (s.quick is not None or not quick)
             and (bench / f"{s.name}.py").is_file()]
    shown = out  # as the user typed it, for the report's command line
    out = out.resolve()  # the benchmarks run in the checkout, not in the caller's folder
    out.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"),
           "PYOPENGL_PLATFORM": os.environ.get("PYOPENGL_PLATFORM", "egl")}
    load = list(os.getloadavg())
    results: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
               TimeElapsedColumn())
    with Progress(*columns, console=console) as progress:
        task = progress.add_task("benchmarks", total=len(steps))
        for s in steps:
            progress.update(task, description=f"benchmarks/{s.name}.py")
            r = run_step(s, bench, out, quick, timeout, env)
            results.append(r)
            mark = "[green]ok[/]" if r["rc"] == 0 else f"[red]FAILED[/] {r['last_stderr']}"
            progress.console.print(f"{s.name}: {mark} ({r['wall_s']:.0f} s)")
            progress.advance(task)
    wall = time.perf_counter() - t0
    # the collator describes the machine; only the load at the start is the runs' own
    runs = {"machine": {"load_avg": load},
            "date": dt.date.today().isoformat(), "quick": quick, "wall_s": round(wall, 1),
            "command": f"lightslab report --out {shown}" + (" --quick" if quick else "")
            + (f" --only {only}" if only else ""),
            "steps": results}
    with staged_output(out / "report_runs.json") as tmp:
        tmp.write_text(json.dumps(runs, indent=1))
    p = subprocess.run([sys.executable, str(bench / "report.py"), "--dir", str(out)],
                       cwd=bench.parent, env=env, capture_output=True, text=True, check=False)
    if p.returncode != 0:
        console.print(f"[red]collating the report failed:[/] {_last_line(p.stderr, p.stdout)}")
        raise typer.Exit(1)
    failed = [r["name"] for r in results if r["rc"] != 0]
    console.print(f"ran {len(results)} benchmarks in {wall / 60:.1f} min"
                  + (f"; [red]failed: {', '.join(failed)}[/] (see the report's Runs)"
                     if failed else ""))
    sys.stdout.write(p.stdout)  # Markdown tables: unwrapped, whatever the terminal width
    if failed:  # the report is written either way; the exit status tells scripts
        raise typer.Exit(1)

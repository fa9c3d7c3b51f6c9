"""The acquisition daemon and its clients: ``lightslab daemon`` runs it; ``scan``, ``status``,
``pause``, ``resume``, ``abort``, ``estop``, ``reset`` and ``scans`` talk to it over its REST
API; ``recipe schema`` prints the recipe JSON Schema.

Clients find the daemon through ``--url`` (env ``LIGHTSLAB_URL``) and its bearer token in
``STATE_DIR/token`` (``--state-dir``, env ``LIGHTSLAB_STATE_DIR``; default
``$XDG_STATE_HOME/lightslab``, i.e. ``~/.local/state/lightslab``). Every request times out
after 5 s, so a hung daemon cannot hang a client. A daemon that is unreachable or refuses
prints one line and exits 1; bad local input exits 2. Times shown are local.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import socket
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Annotated, Any

import httpx
import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn
from rich.table import Table

from lightslab.daemon import DaemonError, DaemonState, ScanRecord, Status
from lightslab.lightfield import LightslabError

from ._errors import err_console, user_errors
from ._usage import CliUsageError, check_output, graceful_interrupt, staged_output

DEFAULT_URL = "http://127.0.0.1:8740"
TIMEOUT_S = 5.0
SSE_READ_TIMEOUT_S = 20.0  # a quiet event stream is re-opened (and /status re-read) this often
POLL_S = 0.5  # /status polling period when the daemon has no event stream
#: In FAILED_STATES a scan ended without finishing (``status --watch`` exits 1).
FAILED_STATES = frozenset({DaemonState.ABORTED, DaemonState.FAULTED, DaemonState.ESTOPPED,
                           DaemonState.INTERRUPTED})
#: ``status --watch`` ends in these states (idle or ready: no scan is running).
END_STATES = FAILED_STATES | {DaemonState.DONE, DaemonState.IDLE, DaemonState.READY}


def default_state_dir() -> Path:
    """``$XDG_STATE_HOME/lightslab``, else ``~/.local/state/lightslab``."""
    base = os.environ.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    return Path(base) / "lightslab"


UrlOpt = Annotated[str, typer.Option("--url", envvar="LIGHTSLAB_URL", help="The daemon's address.")]
StateDirOpt = Annotated[Path | None, typer.Option(
    "--state-dir", envvar="LIGHTSLAB_STATE_DIR", show_default=False,
    help="The daemon's state directory (journal, token); default: lightslab in "
    "$XDG_STATE_HOME, i.e. ~/.local/state.")]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print JSON instead of a table.")]


# -- client --------------------------------------------------------------------------------
class ClientError(LightslabError):
    """One line for the operator; ``unreachable`` when no daemon answered at all."""

    def __init__(self, message: str, unreachable: bool = False) -> None:
        super().__init__(" ".join(message.split()))
        self.unreachable = unreachable


class NoEventStreamError(LightslabError):
    """The daemon has no ``/events`` stream: poll ``/status`` instead."""


class DaemonClient:
    """A thin httpx client for the daemon's REST API; every failure is a :class:`ClientError`."""

    def __init__(self, url: str, state_dir: Path | None, timeout_s: float | None = None) -> None:
        self.url = url.rstrip("/")
        self.token_path = (state_dir or default_state_dir()) / "token"
        self.timeout_s = TIMEOUT_S if timeout_s is None else timeout_s
        try:  # trust_env=False: no proxy from the environment between operator and rig
            self._http = httpx.Client(base_url=self.url, timeout=self.timeout_s, trust_env=False)
        except (httpx.InvalidURL, TypeError, ValueError) as exc:
            raise ClientError(f"bad --url {url!r}: {exc}") from exc

    def token(self) -> str:
        try:
            token = self.token_path.read_text().strip()
        except FileNotFoundError:
            raise ClientError(f"no token file at {self.token_path} (the daemon writes it on "
                              "start; pass its --state-dir or set LIGHTSLAB_STATE_DIR)") from None
        except OSError as exc:
            raise ClientError(f"cannot read token file {self.token_path}: "
                              f"{exc.strerror or exc}") from exc
        if not token:
            raise ClientError(f"token file {self.token_path} is empty")
        return token

    def _headers(self, auth: bool) -> dict[str, str]:
        """POSTs need the token; GETs (open on loopback) send it when there is one."""
        try:
            return {"Authorization": f"Bearer {self.token()}"}
        except ClientError:
            if auth:
                raise
            return {}

    def _transport_error(self, exc: httpx.HTTPError) -> ClientError:
        if isinstance(exc, httpx.TimeoutException):
            return ClientError(f"the daemon at {self.url} did not answer within "
                               f"{self.timeout_s:g} s", unreachable=True)
        if isinstance(exc, httpx.UnsupportedProtocol):
            return ClientError(f"bad --url {self.url!r}: {exc}")
        reason = re.sub(r"^\[Errno -?\d+\]\s*", "", str(exc)).strip().lower() or "no answer"
        return ClientError(f"no daemon at {self.url} ({reason}); start one with: "
                           "lightslab daemon --rig RIG", unreachable=True)

    def _http_error(self, response: httpx.Response) -> ClientError:
        try:
            detail: Any = response.json().get("detail")
        except (ValueError, AttributeError):
            detail = None
        if isinstance(detail, list):  # FastAPI's validation problems
            detail = "; ".join(".".join(map(str, d.get("loc", ()))) + f": {d.get('msg')}"
                               if isinstance(d, dict) else str(d) for d in detail)
        message = f"{detail or response.reason_phrase or response.text[:200]} " \
                  f"(HTTP {response.status_code})"
        if response.status_code == 401:
            message += f"; is {self.token_path} this daemon's token?"
        return ClientError(message)

    def request(self, method: str, path: str, body: dict[str, Any] | None = None) -> Any:
        headers = self._headers(auth=method != "GET")
        try:
            response = self._http.request(method, path, json=body, headers=headers)
        except httpx.HTTPError as exc:
            raise self._transport_error(exc) from exc
        if response.status_code >= 400:
            raise self._http_error(response)
        try:
            return response.json()
        except ValueError as exc:
            raise ClientError(f"{method} {self.url}{path}: the answer is not JSON") from exc

    def status(self) -> Status:
        return _parse(Status, self.request("GET", "/status"), "/status")

    def events(self, last_id: int | None) -> Iterator[tuple[int | None, str, Any]]:
        """Follow ``GET /events`` (SSE), yielding ``(id, kind, data JSON)``, until the stream
        ends or is quiet for SSE_READ_TIMEOUT_S. ``last_id`` goes out as Last-Event-ID."""
        headers = {"Accept": "text/event-stream", **self._headers(auth=False)}
        if last_id is not None:
            headers["Last-Event-ID"] = str(last_id)
        timeout = httpx.Timeout(self.timeout_s, read=SSE_READ_TIMEOUT_S)
        try:
            with self._http.stream("GET", "/events", headers=headers, timeout=timeout) as resp:
                streams = "text/event-stream" in resp.headers.get("content-type", "")
                if resp.status_code in (404, 405) or (resp.status_code < 400 and not streams):
                    raise NoEventStreamError
                if resp.status_code >= 400:
                    resp.read()
                    raise self._http_error(resp)
                ev_id, kind, data = None, "message", []
                for line in resp.iter_lines():
                    if not line:  # a blank line ends an event
                        if data:
                            with contextlib.suppress(ValueError):
                                yield ev_id, kind, json.loads("\n".join(data))
                        kind, data = "message", []
                    field, _, value = line.partition(":")
                    value = value.removeprefix(" ")
                    if field == "id" and value.isdigit():
                        ev_id = int(value)
                    elif field == "event":
                        kind = value
                    elif field == "data":
                        data.append(value)
        except httpx.ReadTimeout:
            return
        except httpx.HTTPError as exc:
            raise self._transport_error(exc) from exc


def _parse(model: Any, data: Any, where: str) -> Any:
    try:
        return model.model_validate(data)
    except ValueError as exc:
        raise ClientError(f"{where}: unexpected answer from the daemon ({str(exc)[:200]})") from exc


@contextlib.contextmanager
def _errors() -> Iterator[None]:
    """Bad local input: one line, exit 2 (``user_errors``); the daemon unreachable or
    refusing: one line, exit 1."""
    with user_errors():
        try:
            yield
        except ClientError as exc:
            err_console.print(f"[bold red]lightslab:[/] {escape(str(exc))}", highlight=False)
            raise typer.Exit(1) from exc
        except DaemonError as exc:  # `daemon`: a busy port, a bad token file
            err_console.print(f"[bold red]error:[/] {escape(str(exc))}", highlight=False)
            raise typer.Exit(2) from exc


# -- formatting ----------------------------------------------------------------------------
def _fmt_time(t: float | None) -> str:
    return time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(t)) if t else "-"


def _fmt_eta(st: Status) -> str:
    """The time left, and whether it is the plan's estimate or measured step times."""
    if st.eta_s is None:
        return "-"
    s = max(0, round(st.eta_s))
    text = f"{s // 3600} h {s % 3600 // 60:02d} min" if s >= 3600 else (
        f"{s // 60} min {s % 60:02d} s" if s >= 60 else f"{s} s")
    return text + (f" ({st.eta_source})" if st.eta_source else "")


def _fmt_where(st: Status) -> str:
    parts = [f"orientation {st.orientation} of {st.orientations}"] if st.orientation else []
    if st.grid_index is not None:
        parts.append(f"grid (iv {st.grid_index[0]}, iu {st.grid_index[1]})")
    return ", ".join(parts)


def _one_line_status(st: Status) -> str:
    scan = f" (scan {st.scan_id}, {st.images_done}/{st.images_total} images)" if st.scan_id else ""
    return f"{st.state}{scan}" + (f": {st.message}" if st.message else "")


def _print_status(st: Status) -> None:
    grid = Table.grid(padding=(0, 2))
    grid.add_column(style="bold")
    grid.add_column()
    pct = f" ({100 * st.images_done / st.images_total:.0f}%)" if st.images_total else ""
    k, iv_iu = st.orientation, st.grid_index
    for key, value in (
            ("state", str(st.state)), ("scan", st.scan_id or "-"),
            ("images", f"{st.images_done}/{st.images_total}{pct}"),
            ("orientation", f"{k} of {st.orientations}" if k is not None else "-"),
            ("grid index", f"iv {iv_iu[0]}, iu {iv_iu[1]}" if iv_iu is not None else "-"),
            ("step", f"{st.step}/{st.steps}"), ("ETA", _fmt_eta(st)),
            ("last error", st.last_error or "-"), ("message", st.message or "-")):
        grid.add_row(key, escape(value))
    console = Console()
    console.print(grid)
    if st.devices:
        table = Table(title="devices")
        for col in ("device", "backend", "health", "detail"):
            table.add_column(col)
        for d in st.devices:
            table.add_row(d.name, d.backend, "ok" if d.ok else "FAULT", escape(d.detail),
                          style="" if d.ok else "red")
        console.print(table)


# -- status --watch ------------------------------------------------------------------------
def _follow(client: DaemonClient, note: Callable[[str, bool], None]) -> Iterator[Status]:
    """Statuses as the daemon reports them: from ``/events`` (re-opened with Last-Event-ID,
    so nothing is missed), else by polling ``/status``. ``note(text, is_log)`` shows the
    daemon's log lines and connection trouble; an unreachable daemon is retried."""
    last_id: int | None = None
    use_sse = True
    while True:
        try:
            if not use_sse:
                time.sleep(POLL_S)
            else:
                try:
                    for ev_id, kind, event in client.events(last_id):
                        last_id = ev_id if ev_id is not None else last_id
                        data = event.get("data") if isinstance(event, dict) else None
                        if not isinstance(data, dict):
                            continue
                        if kind == "progress":
                            with contextlib.suppress(ValueError):
                                yield Status.model_validate(data)
                        elif kind == "log" and data.get("message"):
                            note(str(data["message"]), True)
                        elif kind == "transition":  # the full snapshot that goes with it
                            yield client.status()
                except NoEventStreamError:
                    use_sse = False
            yield client.status()  # polled, or the stream ended or went quiet
        except ClientError as exc:
            if not exc.unreachable:
                raise
            note(f"{exc}; retrying (Ctrl-C stops)", False)
            time.sleep(1.0)


def _bar_fields(st: Status) -> dict[str, Any]:
    return {"total": st.images_total or None, "completed": st.images_done,
            "state": str(st.state), "eta": _fmt_eta(st), "where": _fmt_where(st)}


def _watch(client: DaemonClient) -> int:
    st = client.status()
    if st.state not in END_STATES:
        with Progress(TextColumn("[bold]{task.fields[state]:<11}"), BarColumn(),
                      MofNCompleteColumn(), TextColumn("ETA {task.fields[eta]}"),
                      TextColumn("{task.fields[where]}"), console=Console()) as progress:
            task = progress.add_task("scan", **_bar_fields(st))

            def note(text: str, is_log: bool) -> None:
                if is_log:
                    progress.console.print(escape(text), highlight=False)
                else:
                    progress.update(task, where=escape(text))

            for st in _follow(client, note):  # st: the last status, printed below
                progress.update(task, **_bar_fields(st))
                if st.state in END_STATES:
                    break
    failed = st.state in FAILED_STATES
    typer.echo(_one_line_status(st) + (f"; last error: {st.last_error}"
                                       if failed and st.last_error else ""))
    return 1 if failed else 0


# -- commands ------------------------------------------------------------------------------
def daemon_cmd(
    rig: Annotated[Path, typer.Option(help="Rig file (twin: ports start simulated devices).")],
    state_dir: StateDirOpt = None,
    host: Annotated[str, typer.Option(help="Address to listen on.")] = "127.0.0.1",
    port: Annotated[int, typer.Option(help="TCP port to listen on.")] = 8740,
    time_scale: Annotated[float, typer.Option(help="Simulated twins' speed-up.")] = 1.0,
    no_resume: Annotated[bool, typer.Option(
        "--no-resume", help="Leave interrupted scans for `lightslab resume`.")] = False,
    gantry: Annotated[Path | None, typer.Option(help="Gantry calibration file.")] = None,
    intrinsics: Annotated[Path | None, typer.Option(help="Camera intrinsics file.")] = None,
) -> None:
    """Run the acquisition daemon (the REST API on --host:--port).

    Opens and homes RIG, resumes interrupted scans (unless --no-resume), serves until
    Ctrl-C or SIGTERM, then closes the rig (a running scan is left interrupted).

    Example:
    lightslab daemon --rig configs/rigs/sim.yaml --time-scale 20
    """
    from lightslab.daemon import DaemonService, ensure_token, run_server

    def on_sigterm(*_: object) -> None:  # while starting and closing; run_server has its own
        raise KeyboardInterrupt  # the same clean stop as Ctrl-C

    with _errors(), graceful_interrupt():  # Ctrl-C closes the rig in its own time
        if not 0 <= port <= 65535:
            raise CliUsageError(f"--port {port}: must be 0..65535")
        if not time_scale > 0:
            raise CliUsageError(f"--time-scale must be > 0, got {time_scale:g}")
        directory = state_dir or default_state_dir()
        token = ensure_token(directory)  # a bad token file or a busy port fail before homing
        try:
            socket.create_server((host, port)).close()
        except OSError as exc:
            why = os.strerror(exc.errno) if exc.errno else str(exc)
            raise DaemonError(f"cannot listen on {host}:{port}: {why} "
                              "(is a daemon running already? try: lightslab status)") from exc
        service = DaemonService(rig, directory, time_scale=time_scale, resume=not no_resume,
                                gantry_path=gantry, intrinsics_path=intrinsics)
        previous = signal.signal(signal.SIGTERM, on_sigterm)
        try:
            typer.echo(f"lightslab daemon: opening rig {rig}")
            service.start()
            typer.echo(f"lightslab daemon: serving http://{host}:{port} "
                       f"(token in {directory / 'token'})")
            run_server(service, token, host, port)  # returns on Ctrl-C or SIGTERM
        except KeyboardInterrupt:
            pass
        finally:
            signal.signal(signal.SIGTERM, signal.SIG_IGN)  # let close() finish
            try:
                service.close()
            finally:
                signal.signal(signal.SIGTERM, previous)
            typer.echo("lightslab daemon: stopped")


def scan_cmd(
    recipe: Annotated[Path, typer.Argument(help="Recipe file (configs/recipes/*.yaml).")],
    dry_run: Annotated[bool, typer.Option(
        "--dry-run", help="Check and plan the recipe here; no daemon needed.")] = False,
    out: Annotated[Path | None, typer.Option(help="Output store (overrides the recipe's).")] = None,
    rig: Annotated[Path | None, typer.Option(
        help="--dry-run: the rig to check against (default configs/rigs/sim.yaml).")] = None,
    url: UrlOpt = DEFAULT_URL,
    state_dir: StateDirOpt = None,
) -> None:
    """Start a scan of RECIPE on the daemon, or plan it with --dry-run.

    The last line printed ends with the scan id. --dry-run prints the plan here: counts,
    first and last steps, the soft-limit check and the estimated duration.

    Example:
    lightslab scan configs/recipes/demo.yaml --out scans/demo.lf
    """
    with _errors():
        if dry_run:
            from lightslab.daemon import DEFAULT_SIM_RIG, dry_run_report

            for line in dry_run_report(recipe, rig or DEFAULT_SIM_RIG, out):
                typer.echo(line)
            return
        if rig is not None:
            raise typer.BadParameter("goes with --dry-run; the daemon scans with its own rig",
                                     param_hint="--rig")
        if not recipe.is_file():
            raise FileNotFoundError(f"{recipe}: no such recipe file")
        # Absolute paths: the daemon does not share this shell's working directory.
        body = {"recipe_path": str(recipe.resolve()), "out": str(out.resolve()) if out else None}
        answer = DaemonClient(url, state_dir).request("POST", "/scans", body)
        record: ScanRecord = _parse(ScanRecord, answer, "/scans")
        typer.echo(f"recipe  {record.recipe_path or body['recipe_path']}\noutput  {record.output}\n"
                   f"images  {record.images_total}\nstarted scan {record.id}")


def status_cmd(
    watch: Annotated[bool, typer.Option(
        "--watch", help="Follow the scan with a progress bar until it ends (exit 1 if it "
        "ends aborted, faulted, estopped or interrupted).")] = False,
    json_out: JsonOpt = False,
    url: UrlOpt = DEFAULT_URL,
    state_dir: StateDirOpt = None,
) -> None:
    """The daemon's state, scan progress, ETA, last error and device health.

    Example:
    lightslab status --watch
    """
    with _errors():
        client = DaemonClient(url, state_dir)
        if watch:
            try:
                code = _watch(client)
            except KeyboardInterrupt:
                raise typer.Exit(130) from None
            raise typer.Exit(code)
        st = client.status()
        if json_out:
            typer.echo(st.model_dump_json(indent=2))
        else:
            _print_status(st)


def _control(path: str, body: dict[str, Any] | None, url: str, state_dir: Path | None) -> None:
    with _errors():
        st = _parse(Status, DaemonClient(url, state_dir).request("POST", path, body), path)
        typer.echo(_one_line_status(st))


CONTROLS = {
    "pause": "Pause the scan at the next step boundary (resume continues it).",
    "abort": "Abort the scan.",
    "estop": "Emergency stop: halt all motion now (reset recovers).",
    "reset": "Clear a fault or emergency stop and home the rig again.",
}


def _control_cmd(name: str) -> Callable[..., None]:
    def command(url: UrlOpt = DEFAULT_URL, state_dir: StateDirOpt = None) -> None:
        _control(f"/{name}", None, url, state_dir)

    command.__doc__ = f"{CONTROLS[name]}\n\nExample:\nlightslab {name}\n"
    return command


def resume_cmd(
    scan_id: Annotated[str | None, typer.Argument(
        help="The scan to resume (default: the paused or latest interrupted one).")] = None,
    url: UrlOpt = DEFAULT_URL,
    state_dir: StateDirOpt = None,
) -> None:
    """Resume the paused scan, or an interrupted one (after a crash, power cut or reset).

    Example:
    lightslab resume
    """
    _control("/resume", {"scan_id": scan_id} if scan_id else None, url, state_dir)


def scans_cmd(json_out: JsonOpt = False, url: UrlOpt = DEFAULT_URL,
              state_dir: StateDirOpt = None) -> None:
    """The scan history, oldest first.

    Example:
    lightslab scans --json
    """
    with _errors():
        data = DaemonClient(url, state_dir).request("GET", "/scans")
        records: list[ScanRecord] = [_parse(ScanRecord, r, "/scans")
                                     for r in (data if isinstance(data, list) else [data])]
        if json_out:
            typer.echo(json.dumps([r.model_dump(mode="json") for r in records], indent=2))
            return
        table = Table(title="scans")
        table.add_column("id", no_wrap=True, min_width=max((len(r.id) for r in records), default=2))
        for col in ("state", "images", "output", "started", "finished"):
            table.add_column(col, overflow="fold")
        for r in records:
            table.add_row(r.id, str(r.state), f"{r.images_done}/{r.images_total}",
                          escape(r.output), _fmt_time(r.started_at), _fmt_time(r.finished_at),
                          style="red" if r.state in FAILED_STATES else "")
        Console().print(table)


def recipe_schema_cmd(
    out: Annotated[Path | None, typer.Option(help="Write it here instead of stdout.")] = None,
) -> None:
    """The scan recipe's JSON Schema (for editors and validators).

    Example:
    lightslab recipe schema --out recipe.schema.json
    """
    from lightslab.daemon import recipe_schema

    with _errors():
        text = json.dumps(recipe_schema(), indent=2) + "\n"
        if out is None:
            typer.echo(text, nl=False)
        else:
            check_output(out)
            with staged_output(out) as tmp:
                tmp.write_text(text)
            typer.echo(f"wrote {out}")


def register(app: typer.Typer) -> None:
    app.command("daemon")(daemon_cmd)
    app.command("scan")(scan_cmd)
    app.command("status")(status_cmd)
    app.command("pause")(_control_cmd("pause"))
    app.command("resume")(resume_cmd)
    for name in ("abort", "estop", "reset"):
        app.command(name)(_control_cmd(name))
    app.command("scans")(scans_cmd)
    recipe_app = typer.Typer(name="recipe", no_args_is_help=True, help="""Scan recipes.

    Example:
    lightslab recipe schema --out recipe.schema.json
    """)
    recipe_app.command("schema")(recipe_schema_cmd)
    app.add_typer(recipe_app, name="recipe")

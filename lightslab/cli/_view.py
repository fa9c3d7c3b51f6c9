"""`lightslab view`: the browser viewer (WebGL2) over a light field or a ``.lfz`` file."""

from __future__ import annotations

import socket
from pathlib import Path
from typing import Annotated

import typer
import uvicorn
from rich.console import Console

from lightslab.lightfield import MANIFEST_NAME
from lightslab.lightfield.formats import load_lightfield
from lightslab.viewer import SourceData, StoreData, ViewerData, ViewerDataError, viewer_app

from ._errors import user_errors
from ._open import is_lfz, open_lfz
from ._usage import CliUsageError

console = Console(stderr=True)
DEFAULT_PORT = 8770


def register(app: typer.Typer) -> None:
    app.command("view")(view_cmd)


def viewer_data_for(path: Path) -> ViewerData:
    """What ``path`` holds, as the page reads it: a ``.lfz`` file's VQ form (entropy-decoded
    here: the paper's stage 1) with the depth it carries, a store folder (re-read as it
    fills in, so a scan in progress shows its views as they arrive; its depth channel once
    ``lightslab depth`` wrote one), or any other light field ``load_lightfield`` reads
    (lightpack ``.lid``, Stanford folder). The page offers mode ``depth`` where there is
    depth."""
    if not path.exists():
        raise ViewerDataError(f"{path}: no such file or folder", 404)
    try:
        if is_lfz(path):
            source, header = open_lfz(path)
            return SourceData(source, path.name, str(header.settings.get("mode", "paper")))
        if path.is_dir() and (path / MANIFEST_NAME).is_file():
            data = StoreData(path, path.name)
            data.manifest()  # opens the store now, so a broken one is refused here
            return data
        return SourceData(load_lightfield(path), path.name)
    except ViewerDataError:
        raise
    except (ValueError, OSError) as exc:
        raise ViewerDataError(str(exc), 422) from exc


def _bind(host: str, port: int) -> socket.socket:
    """Bind now, so a port in use is one clear line rather than a server log."""
    sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, port))
    except OSError as exc:
        sock.close()
        why = (exc.strerror or str(exc)).lower()
        raise CliUsageError(f"--port {port}: cannot listen on {host}:{port} ({why}); "
                            "pick another --port") from None
    sock.listen(128)
    return sock


def view_cmd(
    lf_path: Annotated[Path, typer.Argument(
        metavar="LF", help="Light field: a .lfz file, a store folder, a .lid or a Stanford folder.")],
    port: Annotated[int, typer.Option("--port", help="TCP port (0: any free port).")] = DEFAULT_PORT,
    host: Annotated[str, typer.Option("--host", help="Address to listen on.")] = "127.0.0.1",
) -> None:
    """Serve the browser viewer (WebGL2) for one light field and print its URL.

    Modes nearest, uv, uvst, and depth where the light field carries a depth channel
    (`lightslab depth LF`). Serves until Ctrl-C.

    Example:
    lightslab view scan.lfz --port 8770
    """
    with user_errors():
        if not 0 <= port <= 65535:
            raise CliUsageError(f"--port {port}: must be 0..65535")
        try:
            data = viewer_data_for(lf_path)
        except ViewerDataError as exc:
            raise CliUsageError(str(exc)) from exc
        sock = _bind(host, port)
        port = int(sock.getsockname()[1])
        m = data.manifest()
        n_depth = sum(bool(s.get("depth")) for s in m["slabs"])
        depth = (f", depth on {n_depth} slab(s) ({m['depth_bytes'] / 2**20:.1f} MiB when shown)"
                 if n_depth else ", no depth")
        console.print(f"{m['name']}: {m['layout']}, {len(m['slabs'])} slab(s), "
                      f"{m['views_in']} of {m['views_total']} views, {m['bytes'] / 2**20:.1f} MiB to load"
                      f"{depth}")
        # the URL on stdout alone, so scripts can read it
        print(f"http://{host}:{port}/", flush=True)
    server = uvicorn.Server(uvicorn.Config(viewer_app(lambda: data), log_level="warning"))
    server.run(sockets=[sock])

"""The browser viewer at ``/viewer/``: the light field of the newest scan, filling in while
it runs (``docs/viewer-api.md``). Reads from loopback need no token, as for the REST API;
other clients send ``Authorization: Bearer <token>`` (or reach it through an SSH tunnel)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from starlette.responses import JSONResponse

from lightslab.lightfield import MANIFEST_NAME
from lightslab.viewer import StoreData, ViewerData, ViewerDataError, viewer_app

from ._auth import is_loopback, token_matches
from ._models import DaemonState, Service

# a scan in these states may still gain views: the page keeps polling
_UNFINISHED = {DaemonState.SCANNING, DaemonState.PAUSING, DaemonState.PAUSED,
               DaemonState.SUSPENDED, DaemonState.COMPLETING}


def _newest_scan(service: Service) -> ViewerData:
    for rec in reversed(service.list_scans()):
        out = Path(rec.output)
        if (out / MANIFEST_NAME).is_file():  # calibration scans write no light field
            return StoreData(out, f"scan {rec.id}", live=rec.state in _UNFINISHED)
    raise ViewerDataError("the daemon has run no light field scan yet: start one "
                          "(lightslab scan RECIPE) and this page shows it filling in", 503)


class _LoopbackOrToken:
    """ASGI guard: the same read rule as the REST API's GET routes."""

    def __init__(self, app: Any, token: str) -> None:
        self.app = app
        self.token = token

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        if scope["type"] == "http":
            client = scope.get("client")
            if not is_loopback(client[0] if client else None):
                auth = dict(scope.get("headers") or ()).get(b"authorization", b"").decode("latin-1")
                given = auth[7:] if auth.lower().startswith("bearer ") else None
                if not token_matches(given, self.token):
                    resp = JSONResponse({"error": "the viewer needs the daemon's bearer token "
                                                  "from a non-loopback client"}, status_code=401)
                    await resp(scope, receive, send)
                    return
        await self.app(scope, receive, send)


def daemon_viewer(service: Service, token: str) -> Any:
    """The ASGI app the daemon mounts at ``/viewer``."""
    return _LoopbackOrToken(viewer_app(lambda: _newest_scan(service)), token)


"""The daemon's bearer token and who may do what without it.

The token lives in ``STATE_DIR/token`` (mode 0600, created at first start). Every state
change (``POST``) needs ``Authorization: Bearer <token>``; reads (``GET``) are open to
loopback clients only. Behind a reverse proxy on the same host, every client looks like
loopback unless the proxy sends ``X-Forwarded-For`` (uvicorn trusts it from 127.0.0.1).
"""

from __future__ import annotations

import errno
import hmac
import ipaddress
import os
import secrets
import stat
import time
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Annotated

from fastapi import HTTPException, Request, Security
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from ._models import DaemonError

TOKEN_FILE_NAME = "token"
#: Client hosts that count as loopback besides 127.0.0.0/8 and ::1 (Starlette's TestClient).
_TEST_CLIENT_HOSTS = frozenset({"testclient"})
_EMPTY_TOKEN_WAIT_S = 2.0  # another process may have created the file and not yet written it


def ensure_token(state_dir: Path) -> str:
    """The API token of ``state_dir``: created (``state_dir/token``, mode 0600, 256 random
    bits, URL-safe text) at first start, read back afterwards.

    ``state_dir`` is created with mode 0700 if missing. Raises :class:`DaemonError` naming
    the file if it is readable or writable by group/others, not a regular file, owned by
    another user, empty, or cannot be read or written."""
    state_dir = Path(state_dir)
    path = state_dir / TOKEN_FILE_NAME
    try:
        state_dir.mkdir(mode=0o700, parents=True, exist_ok=True)
    except OSError as exc:
        raise DaemonError(f"cannot create state directory {state_dir}: {exc.strerror}") from exc
    token = secrets.token_urlsafe(32)
    try:
        # O_EXCL: never reuse or truncate a file someone else made; 0600 from the first byte.
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o600)
    except FileExistsError:
        return _read_token(path)
    except OSError as exc:
        raise DaemonError(f"cannot create token file {path}: {exc.strerror}") from exc
    try:
        with os.fdopen(fd, "w", encoding="ascii") as f:
            f.write(token + "\n")
    except OSError as exc:
        raise DaemonError(f"cannot write token file {path}: {exc.strerror}") from exc
    return token


def _read_token(path: Path) -> str:
    deadline = time.monotonic() + _EMPTY_TOKEN_WAIT_S
    while True:
        try:
            fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW)
        except OSError as exc:
            why = "is a symbolic link" if exc.errno == errno.ELOOP else f"cannot be read: {exc.strerror}"
            raise DaemonError(f"token file {path} {why}") from exc
        with os.fdopen(fd, "rb") as f:
            st = os.fstat(f.fileno())
            if not stat.S_ISREG(st.st_mode):
                raise DaemonError(f"token file {path} is not a regular file")
            if st.st_mode & 0o077:
                raise DaemonError(
                    f"token file {path} has mode {stat.S_IMODE(st.st_mode):04o}; it must not be "
                    f"readable or writable by others (run: chmod 600 {path})")
            if hasattr(os, "getuid") and st.st_uid != os.getuid():
                raise DaemonError(f"token file {path} belongs to uid {st.st_uid}, not to this user")
            raw = f.read(4096)
        try:
            token = raw.decode("ascii").strip()
        except UnicodeDecodeError as exc:
            raise DaemonError(f"token file {path} is not ASCII text") from exc
        if token:
            return token
        if time.monotonic() > deadline:
            raise DaemonError(f"token file {path} is empty (delete it to make a new token)")
        time.sleep(0.05)


def token_matches(given: str | None, token: str) -> bool:
    """Constant-time comparison of a presented token with the real one."""
    if not given:
        return False
    # Bytes, because compare_digest refuses non-ASCII str (which a client may send).
    return hmac.compare_digest(given.encode("utf-8", "surrogateescape"), token.encode("utf-8"))


def is_loopback(host: str | None) -> bool:
    """Whether a client address is this machine: 127.0.0.0/8, ::1 (also IPv4-mapped) or the
    TestClient's ``testclient``. Unknown (``None``) and host names are not."""
    if host is None:
        return False
    if host in _TEST_CLIENT_HOSTS:
        return True
    try:
        addr = ipaddress.ip_address(host.split("%", 1)[0])
    except ValueError:
        return False
    if isinstance(addr, ipaddress.IPv6Address) and addr.ipv4_mapped is not None:
        addr = addr.ipv4_mapped
    return addr.is_loopback


_bearer = HTTPBearer(auto_error=False, description="token from STATE_DIR/token")
_Credentials = Annotated[HTTPAuthorizationCredentials | None, Security(_bearer)]


def _unauthorized(detail: str) -> HTTPException:
    return HTTPException(status_code=401, detail=detail, headers={"WWW-Authenticate": "Bearer"})


def auth_dependencies(token: str) -> tuple[Callable[..., Awaitable[None]], Callable[..., Awaitable[None]]]:
    """FastAPI dependencies ``(require_token, require_read)``: the first raises 401 unless
    the request carries ``Authorization: Bearer <token>``; the second only for clients
    that are not loopback. Both declare the bearer scheme in the OpenAPI schema."""

    # async: they only compare strings, so they need no threadpool hop.
    async def require_token(credentials: _Credentials) -> None:
        if credentials is None:
            raise _unauthorized("missing bearer token (Authorization: Bearer <STATE_DIR/token>)")
        if not token_matches(credentials.credentials, token):
            raise _unauthorized("wrong bearer token")

    async def require_read(request: Request, credentials: _Credentials) -> None:
        if not is_loopback(request.client.host if request.client else None):
            await require_token(credentials)

    return require_token, require_read

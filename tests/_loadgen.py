"""An open-loop HTTP load generator for the daemon's API (loopback only).

Requests are issued at fixed times ``t0 + i / rate_hz`` by one asyncio dispatcher and sent
over a few keep-alive HTTP/1.1 connections, so a slow response never delays the next
request. Latency is measured from each request's *scheduled* time to the
end of its response: a server that falls behind shows up as latency (queueing included),
not as a lower request rate.

With ``isolate=True`` the same generator runs in a child Python process, so its own work
does not compete for the GIL of a server running in the caller's process (a real client is
another process too).

Usage::

    from _loadgen import run_load
    result = run_load(server.url, rate_hz=200, duration_s=30, isolate=True)
    assert result.errors == 0 and result.p99_ms < 50, result.summary()
"""

from __future__ import annotations

import asyncio
import json
import socket
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field
from urllib.parse import urlsplit

import numpy as np

LOOPBACK_HOSTS = frozenset({"127.0.0.1", "localhost", "::1"})
MAX_REQUESTS = 1_000_000  # hard bound on one run
MAX_DURATION_S = 3600.0


@dataclass
class LoadResult:
    """One run. Latencies (ms, scheduled time to response end) are of the requests that got
    a response, in issue order; ``errors`` counts transport failures, timeouts and non-2xx."""

    url: str
    rate_hz: float
    duration_s: float
    sent: int
    latencies_ms: list[float]
    errors: int
    error_samples: list[str] = field(default_factory=list)
    wall_s: float = 0.0
    max_dispatch_lag_ms: float = 0.0  # how late the dispatcher itself issued a request

    def percentile_ms(self, q: float) -> float:
        """The ``q``-th percentile latency (ms); NaN with no responses."""
        return float(np.percentile(self.latencies_ms, q)) if self.latencies_ms else float("nan")

    @property
    def p50_ms(self) -> float:
        return self.percentile_ms(50)

    @property
    def p99_ms(self) -> float:
        return self.percentile_ms(99)

    @property
    def max_ms(self) -> float:
        return max(self.latencies_ms) if self.latencies_ms else float("nan")

    @property
    def achieved_hz(self) -> float:
        """Responses received per second of wall time (first schedule to last response)."""
        return len(self.latencies_ms) / self.wall_s if self.wall_s > 0 else 0.0

    def summary(self) -> str:
        return (f"{self.sent} requests to {self.url} at {self.rate_hz:g} Hz for {self.duration_s:g} s: "
                f"p50 {self.p50_ms:.2f} ms, p99 {self.p99_ms:.2f} ms, max {self.max_ms:.2f} ms, "
                f"{self.achieved_hz:.1f} Hz achieved, {self.errors} errors, "
                f"dispatch lag up to {self.max_dispatch_lag_ms:.1f} ms"
                + (f"; e.g. {self.error_samples[0]}" if self.error_samples else ""))


def _check_loopback(url: str) -> None:
    parts = urlsplit(url)
    if parts.scheme not in ("http", "https") or parts.hostname not in LOOPBACK_HOSTS:
        raise ValueError(f"run_load only loads this machine (http://127.0.0.1:PORT), not {url!r}")


def run_load(url: str, rate_hz: float, duration_s: float, path: str = "/status", *,
             workers: int = 8, timeout_s: float = 5.0,
             headers: dict[str, str] | None = None, isolate: bool = False) -> LoadResult:
    """GET ``url + path`` at ``rate_hz`` for ``duration_s`` seconds (open loop) and
    return the latencies. ``url`` must be a loopback address. The run issues exactly
    ``round(rate_hz * duration_s)`` requests over at most ``workers`` keep-alive
    connections and ends by ``duration_s + timeout_s`` plus a little, whatever the server
    does. ``isolate``: run in a child process (see above)."""
    _check_loopback(url)
    if not 0 < rate_hz * duration_s <= MAX_REQUESTS or not 0 < duration_s <= MAX_DURATION_S:
        raise ValueError(f"run_load: rate_hz={rate_hz}, duration_s={duration_s} out of bounds "
                         f"(at most {MAX_REQUESTS} requests and {MAX_DURATION_S:g} s)")
    if isolate:
        args = {"url": url, "rate_hz": rate_hz, "duration_s": duration_s, "path": path,
                "workers": workers, "timeout_s": timeout_s, "headers": headers}
        return _run_in_child(args, limit_s=duration_s + 2 * timeout_s + 30)
    return asyncio.run(_load(url, rate_hz, duration_s, path, workers, timeout_s, headers or {}))


class _HttpError(Exception):
    pass


class _ClosedError(_HttpError):
    """The connection ended before a response began."""


async def _read_response(reader: asyncio.StreamReader) -> tuple[int, bool]:
    """One HTTP/1.1 response: (status, whether the server keeps the connection open)."""
    status_line = await reader.readline()
    if not status_line:
        raise _ClosedError("connection closed before the response")
    parts = status_line.split(b" ", 2)
    if len(parts) < 2 or not parts[0].startswith(b"HTTP/1."):
        raise _HttpError(f"bad status line {status_line[:80]!r}")
    status = int(parts[1])
    length: int | None = None
    keep = parts[0] == b"HTTP/1.1"
    while True:
        line = await reader.readline()
        if line in (b"\r\n", b"\n", b""):
            break
        name, _, value = line.partition(b":")
        key = name.strip().lower()
        if key == b"content-length":
            length = int(value.strip())
        elif key == b"connection":
            keep = value.strip().lower() != b"close"
        elif key == b"transfer-encoding":
            raise _HttpError("chunked responses are not expected from /status")
    if length is None:
        raise _HttpError(f"HTTP {status} without Content-Length")
    await reader.readexactly(length)
    return status, keep


async def _load(url: str, rate_hz: float, duration_s: float, path: str, workers: int,
                timeout_s: float, headers: dict[str, str]) -> LoadResult:
    # Raw HTTP/1.1 over asyncio streams, not an HTTP client library: on a two-core machine
    # the client's own CPU (about 1.5 ms a request with httpx) competes with the server it
    # measures; this one costs a fraction of that.
    parts = urlsplit(url)
    host, port = parts.hostname or "127.0.0.1", parts.port or 80
    base = parts.path.rstrip("/")
    extra = "".join(f"{k}: {v}\r\n" for k, v in headers.items())
    request = (f"GET {base}{path} HTTP/1.1\r\nHost: {parts.netloc}\r\n{extra}\r\n").encode()
    n = max(1, round(rate_hz * duration_s))
    latencies = np.full(n, np.nan)
    error_samples: list[str] = []
    errors = 0
    idle: list[tuple[asyncio.StreamReader, asyncio.StreamWriter]] = []
    slots = asyncio.Semaphore(workers)

    async def connect() -> tuple[asyncio.StreamReader, asyncio.StreamWriter]:
        reader, writer = await asyncio.open_connection(host, port)
        sock = writer.get_extra_info("socket")
        if sock is not None:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        return reader, writer

    async def exchange(conn: tuple[asyncio.StreamReader, asyncio.StreamWriter]) -> tuple[int, bool]:
        conn[1].write(request)
        return await _read_response(conn[0])

    async def one(i: int, scheduled: float) -> None:
        nonlocal errors
        async with slots:
            why = ""
            conn = None
            while idle and conn is None:  # the server closes connections idle too long
                conn = idle.pop()
                if conn[0].at_eof():
                    conn[1].close()
                    conn = None
            try:
                remaining = hard_deadline - time.perf_counter()
                if remaining <= 0:  # the server stalled: give up, stay bounded
                    raise TimeoutError("past the run's deadline")
                async with asyncio.timeout(min(timeout_s, remaining)):
                    if conn is None:
                        conn = await connect()
                        status, keep = await exchange(conn)
                    else:
                        try:
                            status, keep = await exchange(conn)
                        except (_ClosedError, ConnectionError):
                            # A reused connection the server closed as we sent: retry once
                            # on a new one (a GET is idempotent; RFC 9112, 9.3.1).
                            conn[1].close()
                            conn = await connect()
                            status, keep = await exchange(conn)
                done = time.perf_counter()
                if 200 <= status < 300:
                    latencies[i] = (done - scheduled) * 1e3
                else:
                    why = f"HTTP {status}"
                if keep:
                    idle.append(conn)
                    conn = None
            except (OSError, TimeoutError, asyncio.IncompleteReadError, ValueError,
                    _HttpError) as exc:
                why = f"{type(exc).__name__}: {exc}"
            if conn is not None:
                conn[1].close()
            if why:
                errors += 1
                if len(error_samples) < 5:
                    error_samples.append(why)

    # One warm-up request opens a connection, so the first sample is not a TCP connect.
    warm = await asyncio.wait_for(connect(), timeout_s)
    _, keep = await asyncio.wait_for(exchange(warm), timeout_s)
    if keep:
        idle.append(warm)
    else:
        warm[1].close()
    t0 = time.perf_counter() + 0.01
    hard_deadline = t0 + duration_s + timeout_s
    max_lag = 0.0
    tasks = []
    for i in range(n):
        scheduled = t0 + i / rate_hz
        wait = scheduled - time.perf_counter()
        if wait > 0:
            await asyncio.sleep(wait)
        max_lag = max(max_lag, time.perf_counter() - scheduled)
        tasks.append(asyncio.create_task(one(i, scheduled)))
    await asyncio.gather(*tasks)  # each is bounded by the deadline
    wall_s = time.perf_counter() - t0
    for _, writer in idle:
        writer.close()
    got = latencies[~np.isnan(latencies)]
    return LoadResult(url=url.rstrip("/") + path, rate_hz=rate_hz, duration_s=duration_s,
                      sent=n, latencies_ms=got.tolist(), errors=errors,
                      error_samples=error_samples, wall_s=wall_s,
                      max_dispatch_lag_ms=max_lag * 1e3)


def _run_in_child(args: dict[str, object], limit_s: float) -> LoadResult:
    done = subprocess.run([sys.executable, __file__, json.dumps(args)], capture_output=True,
                          text=True, timeout=limit_s, check=False)
    if done.returncode != 0:
        raise RuntimeError(f"load generator child failed ({done.returncode}): {done.stderr[-2000:]}")
    return LoadResult(**json.loads(done.stdout.strip().splitlines()[-1]))


if __name__ == "__main__":  # the child of run_load(isolate=True): JSON arguments in, JSON out
    print(json.dumps(asdict(run_load(**json.loads(sys.argv[1])))))

"""An open-loop HTTP load generator for the daemon's API (loopback only).

Requests are issued at fixed times ``t0 + i / rate_hz`` by one dispatcher thread and sent
by a small thread pool over one keep-alive ``httpx.Client``, so a slow response never
delays the next request. Latency is measured from each request's *scheduled* time to the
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

import json
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from urllib.parse import urlsplit

import httpx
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
    ``round(rate_hz * duration_s)`` requests and ends by ``duration_s + timeout_s`` plus a
    little, whatever the server does. ``isolate``: run in a child process (see above)."""
    _check_loopback(url)
    if not 0 < rate_hz * duration_s <= MAX_REQUESTS or not 0 < duration_s <= MAX_DURATION_S:
        raise ValueError(f"run_load: rate_hz={rate_hz}, duration_s={duration_s} out of bounds "
                         f"(at most {MAX_REQUESTS} requests and {MAX_DURATION_S:g} s)")
    if isolate:
        args = {"url": url, "rate_hz": rate_hz, "duration_s": duration_s, "path": path,
                "workers": workers, "timeout_s": timeout_s, "headers": headers}
        return _run_in_child(args, limit_s=duration_s + 2 * timeout_s + 30)
    n = max(1, round(rate_hz * duration_s))
    target = url.rstrip("/") + path
    latencies = np.full(n, np.nan)
    error_samples: list[str] = []
    errors = 0
    lock = threading.Lock()
    limits = httpx.Limits(max_connections=workers, max_keepalive_connections=workers)

    with httpx.Client(timeout=timeout_s, limits=limits, headers=headers) as client:
        # One warm-up request opens a connection, so the first sample is not a TCP connect.
        client.get(target)

        def one(i: int, scheduled: float) -> None:
            nonlocal errors
            if time.perf_counter() > hard_deadline:  # server stalled: give up, stay bounded
                with lock:
                    errors += 1
                return
            try:
                response = client.get(target)
                done = time.perf_counter()
                ok = response.is_success
                why = f"HTTP {response.status_code}" if not ok else ""
            except httpx.HTTPError as exc:
                done, ok, why = time.perf_counter(), False, f"{type(exc).__name__}: {exc}"
            if ok:
                latencies[i] = (done - scheduled) * 1e3
                return
            with lock:
                errors += 1
                if len(error_samples) < 5:
                    error_samples.append(why)

        max_lag = 0.0
        with ThreadPoolExecutor(max_workers=workers, thread_name_prefix="loadgen") as pool:
            t0 = time.perf_counter() + 0.01
            hard_deadline = t0 + duration_s + timeout_s
            for i in range(n):
                scheduled = t0 + i / rate_hz
                wait = scheduled - time.perf_counter()
                if wait > 0:
                    time.sleep(wait)
                max_lag = max(max_lag, time.perf_counter() - scheduled)
                pool.submit(one, i, scheduled)
            # The pool's exit waits for the last responses; each is bounded by timeout_s.
        wall_s = time.perf_counter() - t0

    got = latencies[~np.isnan(latencies)]
    return LoadResult(url=target, rate_hz=rate_hz, duration_s=duration_s, sent=n,
                      latencies_ms=got.tolist(), errors=errors, error_samples=error_samples,
                      wall_s=wall_s, max_dispatch_lag_ms=max_lag * 1e3)


def _run_in_child(args: dict[str, object], limit_s: float) -> LoadResult:
    done = subprocess.run([sys.executable, __file__, json.dumps(args)], capture_output=True,
                          text=True, timeout=limit_s, check=False)
    if done.returncode != 0:
        raise RuntimeError(f"load generator child failed ({done.returncode}): {done.stderr[-2000:]}")
    return LoadResult(**json.loads(done.stdout.strip().splitlines()[-1]))


if __name__ == "__main__":  # the child of run_load(isolate=True): JSON arguments in, JSON out
    print(json.dumps(asdict(run_load(**json.loads(sys.argv[1])))))

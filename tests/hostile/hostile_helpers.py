"""Helpers of the hostile suite: a real server process, and a probe that measures it.

Each case runs against a `gabortex-server` on 127.0.0.1 (CPU) and reports its figures:
the peak RSS growth of the server process over its level before the case, the slowest
`/healthz` answer while the case ran, and (where the case is about work) the time until
the worker is free again. Figures are printed in the terminal summary; tests assert on
behaviour (statuses, bodies, the worker free within the promised time), never on speed.
"""

from __future__ import annotations

import pathlib
import threading
import time

import httpx
from server_process import Server, slow_body  # noqa: F401 (the cases use it)

ROOT = pathlib.Path(__file__).resolve().parents[2]
KEY_A = "hostile-key-a-0123456789abcdef"
KEY_B = "hostile-key-b-fedcba9876543210"
METRICS_KEY = "hostile-metrics-key"
FIGURES: list[tuple[str, str, str]] = []  # (case, figure, value)


def auth(key: str) -> dict[str, str]:
    return {"authorization": f"Bearer {key}"}


def record(case: str, figure: str, value: str) -> None:
    """A figure for the terminal summary (`case: figure = value`)."""
    FIGURES.append((case, figure, value))


def rss_kib(pid: int) -> int:
    """Resident set size of process `pid` in KiB (Linux /proc)."""
    for line in pathlib.Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise RuntimeError("no VmRSS")


class Probe:
    """While a case runs: /healthz every `interval_s` (its latency) and the server's RSS.

    After the `with` block: `peak_rss_growth_mib`, `max_health_s`, `health_failures`.
    """

    def __init__(self, server: Server, case: str, interval_s: float = 0.05):
        self.server = server
        self.case = case
        self.interval_s = interval_s
        self.latencies: list[float] = []
        self.health_failures = 0
        self.peak_kib = 0
        self._stop = threading.Event()

    def _run(self) -> None:
        with httpx.Client(base_url=self.server.url, timeout=30.0) as c:
            while not self._stop.is_set():
                self.peak_kib = max(self.peak_kib, rss_kib(self.server.pid))
                t0 = time.perf_counter()
                try:
                    ok = c.get("/healthz").status_code == 200
                except httpx.TransportError:
                    ok = False
                self.latencies.append(time.perf_counter() - t0)
                self.health_failures += not ok
                self._stop.wait(self.interval_s)
            self.peak_kib = max(self.peak_kib, rss_kib(self.server.pid))

    def __enter__(self):
        self.base_kib = rss_kib(self.server.pid)
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join(60)
        self.peak_rss_growth_mib = max(0, self.peak_kib - self.base_kib) / 1024
        self.max_health_s = max(self.latencies, default=0.0)
        record(self.case, "peak RSS growth", f"{self.peak_rss_growth_mib:.1f} MiB")
        record(self.case, "max /healthz latency", f"{self.max_health_s * 1000:.0f} ms")
        return False


def worker_free_after(url: str, headers: dict, since: float, timeout: float = 30.0) -> float:
    """Seconds from `since` until a 1-point request is answered (the worker is free)."""
    body = {"points": [[0.1, 0.2, 0.3]]}
    deadline = time.monotonic() + timeout
    with httpx.Client(base_url=url, timeout=timeout, headers=headers) as c:
        while True:
            r = c.post("/v1/noise/points", json=body)
            if r.status_code == 200:
                return time.perf_counter() - since
            assert r.status_code in (429, 503), r.text
            assert time.monotonic() < deadline, "the worker did not become free"
            time.sleep(0.05)

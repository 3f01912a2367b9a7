"""One real `gabortex-server` (CPU) per session for the client tests.

Small thresholds make jobs cheap to provoke: renders above 4096 samples are jobs, tiles
of 1024 pixels give several progress steps, and a queue of one request makes 429s easy
to produce.
"""

from __future__ import annotations

import os
import pathlib
import socket
import subprocess
import sys
import threading
import time

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
SERVER_ENV = {
    "GABORTEX_DEVICE": "cpu",
    "GABORTEX_QUEUE_DEPTH": "1",
    "GABORTEX_ASYNC_SAMPLES": "4096",
    "GABORTEX_RENDER_TILE_PIXELS": "1024",
}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="session")
def server_url():
    """The URL of a server started for this session, ready (kernels loaded)."""

    port = free_port()
    env = {
        **os.environ,
        **SERVER_ENV,
        "WARP_CACHE_PATH": os.environ.get("WARP_CACHE_PATH", str(ROOT / ".warp_cache")),
    }
    script = pathlib.Path(sys.executable).with_name("gabortex-server")
    cmd = [str(script)] if script.exists() else [sys.executable, "-m", "service"]
    proc = subprocess.Popen(
        [*cmd, "--host", "127.0.0.1", "--port", str(port), "--log-level", "warning"],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    log: list[str] = []
    threading.Thread(target=lambda: log.extend(proc.stdout), daemon=True).start()
    url = f"http://127.0.0.1:{port}"
    # /readyz answers 503 with Retry-After while kernels load; wait on it, bounded
    from gabortex_client import Client, Retry

    with Client(url, retries=Retry(attempts=200, backoff=0.1, max_delay=0.5)) as probe:
        try:
            probe.info()
            deadline = time.monotonic() + 600  # a cold Warp cache compiles for minutes
            while not probe.ready():
                assert proc.poll() is None and time.monotonic() < deadline, "".join(log)
                probe._sleep(0.25)
        except Exception:
            proc.kill()
            raise AssertionError("server did not start:\n" + "".join(log)) from None
    yield url
    proc.terminate()
    try:
        proc.wait(30)
    except subprocess.TimeoutExpired:
        proc.kill()

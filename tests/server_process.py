"""A real `gabortex-server` process on a free loopback port, for the suites that need one
(hostile cases, scale-out faults): its environment, readiness, logs, stop and kill."""

from __future__ import annotations

import os
import pathlib
import socket
import subprocess
import sys
import threading
import time

import httpx

ROOT = pathlib.Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """A `gabortex-server` subprocess on a free port with `env` on top of the CPU defaults."""

    def __init__(self, env: dict[str, str]):
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        full = {
            **os.environ,
            "GABORTEX_DEVICE": "cpu",
            "WARP_CACHE_PATH": os.environ.get("WARP_CACHE_PATH", str(ROOT / ".warp_cache")),
            **env,
        }
        script = pathlib.Path(sys.executable).with_name("gabortex-server")
        cmd = [str(script)] if script.exists() else [sys.executable, "-m", "service"]
        self.proc = subprocess.Popen(
            [*cmd, "--host", "127.0.0.1", "--port", str(self.port), "--log-level", "warning"],
            cwd=ROOT,
            env=full,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        self.log: list[str] = []
        threading.Thread(target=lambda: self.log.extend(self.proc.stdout), daemon=True).start()

    @property
    def pid(self) -> int:
        return self.proc.pid

    def wait_ready(self, timeout: float = 600.0) -> None:
        deadline = time.monotonic() + timeout
        with httpx.Client(base_url=self.url, timeout=5.0) as c:
            while time.monotonic() < deadline:
                assert self.proc.poll() is None, "server exited:\n" + "".join(self.log)
                try:
                    if c.get("/readyz").status_code == 200:
                        return
                except httpx.TransportError:
                    pass
                time.sleep(0.2)  # a starting server: nothing to wait on but its socket
        raise AssertionError("server not ready:\n" + "".join(self.log))

    def kill(self) -> None:
        """SIGKILL: a process that dies mid-request (the scale-out fault tests)."""
        self.proc.kill()
        self.proc.wait(10)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                self.proc.kill()

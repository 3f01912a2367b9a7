"""Helpers of the scale-out suite: a local redis-server, gabortex-server processes that
share it, and small requests whose answers are compared between processes."""

from __future__ import annotations

import json
import os
import pathlib
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time

import httpx
import pytest
import trimesh

ROOT = pathlib.Path(__file__).resolve().parents[2]
KEY_A = "scaleout-key-a-0123456789abcdef"
KEY_B = "scaleout-key-b-fedcba9876543210"
NOISE = {"frequency": 3.0, "impulses": 8.0, "seed": 7}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def auth(key: str) -> dict[str, str]:
    return {"authorization": f"Bearer {key}"}


def ball() -> bytes:
    return trimesh.creation.icosphere(2).export(file_type="ply")


def render_form(width: int, height: int, spp: int, as_job: bool) -> dict:
    params = {"noise": NOISE, "camera": {"width": width, "height": height}, "spp": spp}
    if as_job:
        params["async"] = True
    return {"files": {"mesh": ("ball.ply", ball())}, "data": {"params": json.dumps(params)}}


def parse_sse(lines):
    """(event, data) pairs of an event stream; comments skipped."""
    event = None
    for line in lines:
        if line.startswith("event: "):
            event = line[len("event: ") :]
        elif line.startswith("data: "):
            yield event, json.loads(line[len("data: ") :])


class RedisServer:
    """A throw-away redis-server on a free loopback port (no persistence)."""

    def __init__(self):
        binary = shutil.which("redis-server")
        if binary is None:
            pytest.skip(
                "scale-out: no redis-server binary (apt-get install redis-server; "
                ".ci/run installs it when missing)"
            )
        self.port = free_port()
        self.url = f"redis://127.0.0.1:{self.port}/0"
        self.dir = tempfile.mkdtemp(prefix="gabortex-redis-")
        self.proc = subprocess.Popen(
            [
                binary,
                "--port",
                str(self.port),
                "--bind",
                "127.0.0.1",
                "--save",
                "",
                "--appendonly",
                "no",
                "--dir",
                self.dir,
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        import redis

        self.client = redis.Redis.from_url(self.url)
        deadline = time.monotonic() + 30
        while True:
            try:
                self.client.ping()
                break
            except redis.ConnectionError:
                assert self.proc.poll() is None, "redis-server exited"
                assert time.monotonic() < deadline, "redis-server did not answer"
                time.sleep(0.1)  # a starting server: nothing to wait on but its socket

    def stop(self) -> None:
        self.proc.terminate()
        self.proc.wait(10)
        shutil.rmtree(self.dir, ignore_errors=True)


class Server:
    """A `gabortex-server` subprocess on a free port (CPU) with `env` on top."""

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
        self.proc.kill()
        self.proc.wait(10)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                self.proc.kill()

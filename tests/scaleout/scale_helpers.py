"""Helpers of the scale-out suite: a local redis-server, gabortex-server processes that
share it, and small requests whose answers are compared between processes."""

from __future__ import annotations

import contextlib
import json
import pathlib
import shutil
import subprocess
import tempfile
import time

import pytest
import trimesh
from server_process import Server, free_port

ROOT = pathlib.Path(__file__).resolve().parents[2]
KEY_A = "scaleout-key-a-0123456789abcdef"
KEY_B = "scaleout-key-b-fedcba9876543210"
NOISE = {"frequency": 3.0, "impulses": 8.0, "seed": 7}
FIGURES: list[tuple[str, str, str]] = []  # (case, figure, value)


def record(case: str, figure: str, value) -> None:
    """A figure for the terminal summary (`case: figure = value`)."""
    FIGURES.append((case, figure, str(value)))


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


@contextlib.contextmanager
def servers(*envs):
    """Service processes, one per environment, ready; stopped at the end."""
    started = [Server(e) for e in envs]
    try:
        for s in started:
            s.wait_ready()
        yield started
    finally:
        for s in started:
            s.stop()

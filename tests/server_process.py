"""A real `gabortex-server` process on a free loopback port, for the suites that need one
(hostile cases, scale-out faults): its environment, readiness, logs, stop and kill."""

from __future__ import annotations

import contextlib
import json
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


def post_while_sending(
    url: str, path: str, headers: dict[str, str], body: bytes, chunk: int = 64 * 1024
) -> tuple[int, dict[str, str], dict]:
    """POST `body` over a raw socket a chunk at a time, as a client (or a balancer) does
    that is still writing when the server has already decided, then read one answer by its
    Content-Length: (status, headers, problem). A reset (the answer lost) raises."""
    where = httpx.URL(url)
    head = f"POST {path} HTTP/1.1\r\nhost: localhost\r\n"
    head += "".join(f"{k}: {v}\r\n" for k, v in headers.items()) + "\r\n"
    with socket.create_connection((where.host, where.port), timeout=30) as sock:
        sock.sendall(head.encode())
        for k in range(0, len(body), chunk):
            sock.sendall(body[k : k + chunk])
            time.sleep(0.003)
        raw = b""
        while b"\r\n\r\n" not in raw:
            data = sock.recv(65536)
            assert data, f"closed before a whole answer: {raw!r}"
            raw += data
        head_bytes, _, content = raw.partition(b"\r\n\r\n")
        lines = head_bytes.decode("latin-1").split("\r\n")
        fields = {k.lower(): v for k, v in (line.split(": ", 1) for line in lines[1:])}
        while len(content) < int(fields["content-length"]):
            data = sock.recv(65536)
            assert data, f"closed before a whole answer: {raw + content!r}"
            content += data
    return int(lines[0].split()[1]), fields, json.loads(content)


def chunked(body: bytes, step: int = 256 * 1024) -> bytes:
    """`body` in HTTP/1.1 chunked transfer coding."""
    parts = (body[k : k + step] for k in range(0, len(body), step))
    return b"".join(b"%x\r\n%s\r\n" % (len(p), p) for p in parts) + b"0\r\n\r\n"


@contextlib.contextmanager
def slow_body(url: str, path: str, headers: dict, first: bytes, total: int):
    """A request whose body is sent in part (`first` of `total` bytes) and then held: the
    request is in flight until the block ends, when the connection is closed."""
    host, port = url.removeprefix("http://").split(":")
    sock = socket.create_connection((host, int(port)))
    head = [f"POST {path} HTTP/1.1", f"host: {host}", f"content-length: {total}"]
    head += [f"{k}: {v}" for k, v in headers.items()]
    sock.sendall(("\r\n".join(head) + "\r\n\r\n").encode() + first)
    try:
        yield sock
    finally:
        sock.close()

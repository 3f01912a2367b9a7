"""The integration suite's server: `GABORTEX_URL`, or a local `gabortex-server` it starts.

The suite speaks to the service over HTTP only. With `GABORTEX_URL` unset (`make test`) a
session fixture starts the console script on a free port of 127.0.0.1 on the CPU, with the
small limits of `LOCAL_LIMITS` (the compose file sets the same ones), and waits for
`/readyz`; the restart test stops and starts that process. Against `GABORTEX_URL` the
restart test runs `GABORTEX_RESTART_CMD` (a shell command that restarts the server), or is
skipped with that reason.
"""

from __future__ import annotations

import os
import pathlib
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time

import httpx
import pytest

# Small limits, so that every limit can be crossed with a cheap request.
LOCAL_LIMITS = {
    "GABORTEX_MAX_BODY_BYTES": str(4 * 1024 * 1024),
    "GABORTEX_MAX_JSON_BYTES": str(1024 * 1024),
    "GABORTEX_MAX_POINTS": "50000",
    "GABORTEX_MAX_VERTICES": "20000",
    "GABORTEX_MAX_FACES": "40000",
    "GABORTEX_MAX_IMAGE_PIXELS": str(512 * 512),
    "GABORTEX_MAX_SPECTRUM_SIZE": "129",
}
READY_TIMEOUT_S = float(os.environ.get("GABORTEX_READY_TIMEOUT", "300"))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_ready(url: str, timeout: float = READY_TIMEOUT_S, proc=None, log=()) -> None:
    """Block until GET /readyz answers 200 (it answers 503 while kernels load)."""
    deadline = time.monotonic() + timeout
    last = None
    with httpx.Client(base_url=url, timeout=5.0) as client:
        while time.monotonic() < deadline:
            if proc is not None and proc.poll() is not None:
                raise RuntimeError("server exited:\n" + "".join(log))
            try:
                r = client.get("/readyz")
                if r.status_code == 200:
                    return
                last = f"{r.status_code} {r.text[:200]}"
            except httpx.TransportError as exc:
                last = repr(exc)
            time.sleep(0.2)  # a server starting up: nothing to wait on but its socket
    raise TimeoutError(f"{url}/readyz not ready after {timeout} s (last: {last})")


class LocalServer:
    """`gabortex-server` in a child process; its output drained by a thread."""

    def __init__(self) -> None:
        self.port = _free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.proc = None
        self.log: list[str] = []

    def start(self) -> None:
        root = pathlib.Path(__file__).resolve().parents[2]
        env = {
            **os.environ,
            **LOCAL_LIMITS,
            "GABORTEX_DEVICE": os.environ.get("GABORTEX_DEVICE", "cpu"),
            "WARP_CACHE_PATH": os.environ.get("WARP_CACHE_PATH", str(root / ".warp_cache")),
        }
        script = pathlib.Path(sys.executable).with_name("gabortex-server")
        cmd = [str(script)] if script.exists() else [sys.executable, "-m", "service"]
        self.log = []
        self.proc = subprocess.Popen(
            [*cmd, "--host", "127.0.0.1", "--port", str(self.port), "--log-level", "warning"],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        threading.Thread(target=self._drain, args=(self.proc,), daemon=True).start()
        wait_ready(self.url, proc=self.proc, log=self.log)

    def _drain(self, proc) -> None:
        for line in proc.stdout:
            self.log.append(line)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
        self.proc = None

    def restart(self) -> None:
        self.stop()
        self.start()


class RemoteServer:
    """A server at GABORTEX_URL; restartable when GABORTEX_RESTART_CMD is given."""

    def __init__(self, url: str) -> None:
        self.url = url.rstrip("/")
        self.restart_cmd = os.environ.get("GABORTEX_RESTART_CMD")

    def start(self) -> None:
        wait_ready(self.url)

    def stop(self) -> None:
        pass

    def restart(self) -> None:
        if not self.restart_cmd:
            pytest.skip(
                "restart: GABORTEX_URL is a server this suite cannot restart; give "
                "GABORTEX_RESTART_CMD (a shell command that restarts it) to test a restart"
            )
        subprocess.run(self.restart_cmd, shell=True, check=True, timeout=300)
        wait_ready(self.url)


@pytest.fixture(scope="session")
def server():
    """The server under test (started, ready); stopped at the end when local."""
    url = os.environ.get("GABORTEX_URL")
    if not url and shutil.which("gabortex-server") is None and not _service_importable():
        pytest.fail("GABORTEX_URL unset and no gabortex-server to start locally")
    srv = RemoteServer(url) if url else LocalServer()
    srv.start()
    yield srv
    srv.stop()


def _service_importable() -> bool:
    try:
        import service  # noqa: F401
    except ImportError:
        return False
    return True


class Requested:
    """What the suite asked of the server: (method, path) -> statuses answered, recorded by
    the `client` fixture's response hook, and why the record may be partial (tests not
    collected, deselected or skipped), for the coverage test that runs last."""

    def __init__(self) -> None:
        self.statuses: dict[tuple[str, str], set[int]] = {}
        self.partial: list[str] = []

    def record(self, response: httpx.Response) -> None:
        key = (response.request.method.lower(), response.request.url.path)
        self.statuses.setdefault(key, set()).add(response.status_code)


REQUESTED = Requested()
HERE = pathlib.Path(__file__).resolve().parent
COVERAGE_TEST = "test_every_documented_operation_is_requested"


def _here(path) -> bool:
    return pathlib.Path(str(path)).resolve().parent == HERE


def pytest_collection_modifyitems(config, items):
    """The coverage test runs after every other test; a partial run is noted."""
    files = {item.path.name for item in items if _here(item.path)}
    missing = sorted(p.name for p in HERE.glob("test_*.py") if p.name not in files)
    if files and missing:
        REQUESTED.partial.append(f"not collected: {', '.join(missing)}")
    last = [item for item in items if item.name == COVERAGE_TEST]
    items[:] = [item for item in items if item.name != COVERAGE_TEST] + last


def pytest_deselected(items):
    names = [item.nodeid for item in items if _here(item.path)]
    if names:
        REQUESTED.partial.append(f"{len(names)} deselected")


def pytest_runtest_logreport(report):
    if report.skipped and _here(report.fspath) and COVERAGE_TEST not in report.nodeid:
        REQUESTED.partial.append(f"skipped: {report.nodeid}")


@pytest.fixture(scope="session")
def requested() -> Requested:
    return REQUESTED


@pytest.fixture(scope="session")
def client(server):
    """An httpx client on the server's base URL (follows the server across restarts); every
    response is recorded in REQUESTED."""
    with httpx.Client(
        base_url=server.url, timeout=120.0, event_hooks={"response": [REQUESTED.record]}
    ) as c:
        yield c


@pytest.fixture(scope="session")
def info(client) -> dict:
    r = client.get("/v1/info")
    assert r.status_code == 200, r.text
    return r.json()


@pytest.fixture(scope="session")
def openapi(client) -> dict:
    r = client.get("/openapi.json")
    assert r.status_code == 200, r.text
    return r.json()

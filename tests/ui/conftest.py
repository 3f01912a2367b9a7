"""The designer's browser tests: a real `gabortex-server` and Debian's Chromium, headless,
driven by Selenium through chromium-driver.

Where `chromium` or `chromedriver` is missing every test here is skipped with that reason
(`make test` says so too). Screenshots go to tests/artifacts/ (ignored by git) for review.
"""

from __future__ import annotations

import os
import pathlib
import shutil
import socket
import subprocess
import sys
import threading
import time

import httpx
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
ARTIFACTS = ROOT / "tests" / "artifacts"
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMEDRIVER = shutil.which("chromedriver")
MISSING = (
    "no Chromium here (needs Debian's chromium and chromium-driver: "
    "apt-get install -y chromium chromium-driver)"
)
READY_TIMEOUT_S = 600  # a cold Warp cache compiles for minutes

try:
    from selenium import webdriver
except ImportError:  # the dev extra not installed
    webdriver = None
    MISSING = "selenium is not installed (pip install -e '.[dev]')"
HERE = pathlib.Path(__file__).parent
SKIPPED: list[str] = []


def pytest_collection_modifyitems(config, items):
    if webdriver is not None and CHROMIUM and CHROMEDRIVER:
        return
    for item in items:
        if pathlib.Path(item.fspath).is_relative_to(HERE):
            item.add_marker(pytest.mark.skip(reason=MISSING))
            SKIPPED.append(item.nodeid)


def pytest_terminal_summary(terminalreporter):
    if SKIPPED:
        terminalreporter.write_line(
            f"browser tests SKIPPED ({len(SKIPPED)} in tests/ui): {MISSING}", yellow=True
        )


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_server(extra_env: dict[str, str] | None = None):
    """A `gabortex-server` on a free port (CPU), ready; returns (url, process)."""
    port = _free_port()
    env = {
        **os.environ,
        "GABORTEX_DEVICE": "cpu",
        "GABORTEX_API_KEYS": "",
        "WARP_CACHE_PATH": os.environ.get("WARP_CACHE_PATH", str(ROOT / ".warp_cache")),
        **(extra_env or {}),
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
    deadline = time.monotonic() + READY_TIMEOUT_S
    with httpx.Client(timeout=5) as probe:
        while True:
            assert proc.poll() is None and time.monotonic() < deadline, "".join(log)
            try:
                if probe.get(url + "/readyz").status_code == 200:
                    break
            except httpx.TransportError:
                pass
            time.sleep(0.2)  # polling a starting process, not waiting on the page
    return url, proc


def stop_server(proc) -> None:
    proc.terminate()
    try:
        proc.wait(10)
    except subprocess.TimeoutExpired:
        proc.kill()


@pytest.fixture(scope="session")
def ui_server():
    """An open server (no API keys) for the designer's tests."""
    url, proc = start_server()
    yield url
    stop_server(proc)


@pytest.fixture(scope="session")
def browser():
    """One headless Chromium for the session (a fresh page per test through `page`)."""
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for arg in (
        "--headless=new",
        "--no-sandbox",  # CI runs as root
        "--disable-dev-shm-usage",
        "--disable-gpu",
        "--window-size=1400,1000",
        "--force-device-scale-factor=1",
    ):
        options.add_argument(arg)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=options)
    yield driver
    driver.quit()


@pytest.fixture
def shot(browser, request):
    """shot(name): a screenshot of the page in tests/artifacts/<test>-<name>.png."""
    ARTIFACTS.mkdir(parents=True, exist_ok=True)

    def take(name: str) -> pathlib.Path:
        path = ARTIFACTS / f"{request.node.name}-{name}.png"
        browser.save_screenshot(str(path))
        return path

    return take

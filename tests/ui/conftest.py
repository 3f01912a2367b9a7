"""The designer's browser tests: a real `gabortex-server` and Debian's Chromium, headless,
driven by Selenium through chromium-driver.

Where `chromium` or `chromedriver` is missing every test here is skipped with that reason
(`make test` says so too). Screenshots go to tests/artifacts/ (ignored by git) for review.
"""

from __future__ import annotations

import pathlib
import shutil

import pytest
from server_process import Server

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


def start_server(extra_env: dict[str, str] | None = None):
    """A `gabortex-server` on a free port (CPU, open unless extra_env sets keys), ready;
    returns (url, server)."""
    server = Server({"GABORTEX_API_KEYS": "", **(extra_env or {})})
    server.wait_ready(READY_TIMEOUT_S)
    return server.url, server


def stop_server(server: Server) -> None:
    server.stop()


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

"""The hostile suite's server: API keys on, small limits, one worker; figures at the end."""

from __future__ import annotations

import pytest
from hostile_helpers import FIGURES, KEY_A, KEY_B, METRICS_KEY, auth
from server_process import Server

SERVER_ENV = {
    "GABORTEX_API_KEYS": f"{KEY_A},{KEY_B}",
    "GABORTEX_METRICS_KEY": METRICS_KEY,
    "GABORTEX_KEY_CONCURRENCY": "2",
    "GABORTEX_KEY_RATE": "1000/second",  # schemathesis sends ~100 a second
    "GABORTEX_WORKERS": "1",
    "GABORTEX_QUEUE_DEPTH": "8",
    "GABORTEX_ASYNC_SAMPLES": "4096",
    "GABORTEX_RENDER_TILE_PIXELS": "1024",
    "GABORTEX_WORK_BUDGET_S": "3",
    "GABORTEX_MAX_VERTICES": "1000000",
    "GABORTEX_MAX_FACES": "2000000",
    # small images, spectra and octave counts keep the schemathesis run short
    "GABORTEX_MAX_IMAGE_PIXELS": str(1024 * 1024),
    "GABORTEX_MAX_SPECTRUM_SIZE": "17",
    "GABORTEX_MAX_OCTAVES": "4",
}


@pytest.fixture(scope="session")
def server():
    srv = Server(SERVER_ENV)
    try:
        srv.wait_ready()
        yield srv
    finally:
        srv.stop()


@pytest.fixture
def a() -> dict[str, str]:
    return auth(KEY_A)


@pytest.fixture
def b() -> dict[str, str]:
    return auth(KEY_B)


def pytest_terminal_summary(terminalreporter):
    if not FIGURES:
        return
    terminalreporter.section("hostile figures")
    for case, figure, value in FIGURES:
        terminalreporter.write_line(f"{case}: {figure} = {value}")

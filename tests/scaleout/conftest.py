"""The scale-out suite: jobs shared through Redis by several service processes, and the
Ray Serve application (skipped, with the reason, where redis-server or ray is missing)."""

from __future__ import annotations

import pytest
from scale_helpers import FIGURES, RedisServer


@pytest.fixture(scope="session")
def redis_server():
    srv = RedisServer()
    try:
        yield srv
    finally:
        srv.stop()


def pytest_terminal_summary(terminalreporter):
    if not FIGURES:
        return
    terminalreporter.section("scale-out figures")
    for case, figure, value in FIGURES:
        terminalreporter.write_line(f"{case}: {figure} = {value}")

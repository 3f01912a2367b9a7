"""The scale-out suite: jobs shared through Redis by several service processes, and the
Ray Serve application (skipped, with the reason, where redis-server or ray is missing)."""

from __future__ import annotations

import pytest
from scale_helpers import RedisServer


@pytest.fixture(scope="session")
def redis_server():
    srv = RedisServer()
    try:
        yield srv
    finally:
        srv.stop()

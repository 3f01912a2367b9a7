"""Fixtures for the service tests: one app on the CPU per module."""

from __future__ import annotations

import pytest
from svc_helpers import app_client


@pytest.fixture(scope="module")
def client():
    with app_client() as c:
        yield c

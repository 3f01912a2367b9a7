"""Fixtures for the service tests: one app per module on each device.

`client` runs every test that uses it on the CPU and, where Warp finds a CUDA device, on
CUDA too (the `device` fixture says which; tests compare with the core on that same
device). Without a GPU the CUDA cases are skipped, and the summary says so.
"""

from __future__ import annotations

import pytest
from svc_helpers import DEVICES, app_client


@pytest.fixture(scope="module", params=DEVICES)
def device(request) -> str:
    """The Warp device the module's app runs on: "cpu", or "cuda:0"."""
    return request.param


@pytest.fixture(scope="module")
def client(device):
    with app_client(device=device) as c:
        yield c

"""Helpers for the service tests (a uniquely named module: tests/ has no packages)."""

from __future__ import annotations

import contextlib
import io
import os
import tempfile
import warnings

import numpy as np
import pytest

with warnings.catch_warnings():
    warnings.simplefilter("ignore")  # starlette's TestClient nags about httpx2
    from fastapi.testclient import TestClient

import warp_kernels
from service.config import Settings
from service.main import create_app

PROBLEM = "application/problem+json"


def _cuda_available() -> bool:
    import warp as wp

    warp_kernels._runtime.init()
    return wp.is_cuda_available()


# the devices the service suites run on (the `device` fixture's params)
DEVICES = [
    "cpu",
    pytest.param(
        "cuda:0",
        marks=pytest.mark.skipif(
            not _cuda_available(), reason="no CUDA device: the service ran on the CPU only"
        ),
    ),
]


@contextlib.contextmanager
def app_client(device: str = "cpu", **overrides):
    """A TestClient around a fresh app on `device` (lifespan run: kernels loaded)."""
    settings = Settings(device=device, **overrides)
    # a loopback Host: TestClient's own "testserver" is not a name the app answers to
    with TestClient(create_app(settings), base_url="http://127.0.0.1") as client:
        yield client


def npy(arr) -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.asarray(arr))
    return buf.getvalue()


def from_npy(data: bytes) -> np.ndarray:
    return np.load(io.BytesIO(data), allow_pickle=False)


def assert_problem(response, status: int, field: str | None = None) -> dict:
    """An RFC 9457 body with this status, naming `field` among its errors."""
    assert response.status_code == status, response.text
    assert response.headers["content-type"].startswith(PROBLEM)
    body = response.json()
    assert body["status"] == status
    assert body["title"] and body["detail"] and body["type"].startswith("https://")
    if field is not None:
        fields = [e["field"] for e in body.get("errors", [])]
        assert field in fields, (field, body)
    return body


def rng_points(n: int, dim: int = 3, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-1.0, 1.0, (n, dim))


@contextlib.contextmanager
def image_input(data: bytes, ext: str):
    """An OpenImageIO ImageInput over image bytes (its Python API reads files: a temp
    file, removed afterwards)."""
    import OpenImageIO as oiio

    fd, path = tempfile.mkstemp(suffix="." + ext)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    try:
        inp = oiio.ImageInput.open(path)
        assert inp is not None, oiio.geterror()
        try:
            yield inp
        finally:
            inp.close()
    finally:
        os.remove(path)


def decode_image(data: bytes, ext: str) -> tuple[np.ndarray, list[str]]:
    """Image bytes -> ((H, W, C) array in the file's own pixel type, channel names)."""
    with image_input(data, ext) as inp:
        spec = inp.spec()
        return np.asarray(inp.read_image(spec.format)), list(spec.channelnames)


def mip_levels(data: bytes, ext: str) -> tuple[list[np.ndarray], list]:
    """Every MIP level of a file ((H, W, C) float32 each) and its spec, as OpenImageIO's
    reader sees them; asserts they are one image's levels, not subimages."""
    with image_input(data, ext) as inp:
        levels, specs = [], []
        while inp.seek_subimage(0, len(levels)):
            specs.append(inp.spec().copy())
            levels.append(inp.read_image("float"))
        assert not inp.seek_subimage(1, 0), "the levels are one image's, not subimages"
        return levels, specs

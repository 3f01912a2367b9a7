"""POST /v1/noise/points with one raw .npy body (application/x-npy): the same values as
multipart and the core, parameters from the query, and its own error classes."""

from __future__ import annotations

import json

import numpy as np
import pytest
from svc_helpers import assert_problem, from_npy, npy, rng_points

from warp_kernels import GaborNoise

NOISE = {"frequency": 3.0, "impulses": 8.0, "seed": 7}
NPY = "application/x-npy"


def post_raw(client, body: bytes, params=None, accept=NPY):
    query = {} if params is None else {"params": json.dumps(params)}
    return client.post(
        "/v1/noise/points",
        content=body,
        params=query,
        headers={"content-type": NPY, "accept": accept},
    )


@pytest.mark.parametrize("dtype", ["<f4", ">f8", "<i4"])
def test_raw_npy_equals_multipart_and_core(client, device, dtype):
    p = (rng_points(3001) * (50 if dtype == "<i4" else 1)).astype(dtype)
    params = {"noise": NOISE, "mode": "solid"}
    r = post_raw(client, npy(p), params)
    assert r.status_code == 200, r.text
    values = from_npy(r.content)
    want = GaborNoise(**NOISE).evaluate(p.astype(np.float64), mode="solid", device=device)
    np.testing.assert_array_equal(values, want)
    assert values.std() > 0.1
    multi = client.post(
        "/v1/noise/points",
        data={"params": json.dumps(params)},
        files={"points": ("p.npy", npy(p), NPY)},
        headers={"accept": NPY},
    )
    np.testing.assert_array_equal(from_npy(multi.content), values)


def test_raw_npy_planar_fortran_order_and_default_params(client, device):
    p = np.asfortranarray(rng_points(500, 2, seed=4))
    r = post_raw(client, npy(p), {"noise": NOISE, "mode": "planar"}, accept="application/json")
    assert r.status_code == 200, r.text
    want = GaborNoise(**NOISE).evaluate(np.ascontiguousarray(p), mode="planar", device=device)
    np.testing.assert_array_equal(np.float32(r.json()["values"]), want)
    r = post_raw(client, npy(rng_points(50)))  # no params: the defaults
    want = GaborNoise().evaluate(rng_points(50), mode="solid", device=device)
    np.testing.assert_array_equal(from_npy(r.content), want)


def test_raw_npy_errors_name_their_field(client):
    good = npy(rng_points(10))
    assert_problem(post_raw(client, b"not an npy file at all"), 422, "points")
    assert_problem(post_raw(client, b""), 422, "points")
    assert_problem(post_raw(client, good[:-4]), 422, "points")  # data shorter than its header
    assert_problem(post_raw(client, good + b"\0" * 8), 422, "points")
    assert_problem(post_raw(client, npy(np.array(["a", "b"]))), 422, "points")
    assert_problem(post_raw(client, npy(rng_points(10, 4))), 422, "points")
    bad = rng_points(10)
    bad[3, 1] = np.nan
    assert_problem(post_raw(client, npy(bad)), 422, "points")
    r = post_raw(client, good, {"noise": NOISE, "mode": "surface"})
    assert_problem(r, 422, "normals")  # surface mode needs multipart
    r = client.post(
        "/v1/noise/points",
        content=good,
        params={"params": "{not json"},
        headers={"content-type": NPY},
    )
    assert_problem(r, 422, "params")
    assert_problem(post_raw(client, good, {"noise": {"frequency": -1}}), 422, "noise.frequency")

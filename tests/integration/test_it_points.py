"""POST /v1/noise/points over HTTP: JSON and .npy bodies, noise properties, limits, errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
from it_helpers import NOISE, NPY, assert_problem, from_npy, npy, rng_points


def post_npy(client, params: dict, **arrays):
    files = {"params": (None, json.dumps(params), "application/json")}
    files.update({k: (f"{k}.npy", npy(v), NPY) for k, v in arrays.items()})
    return client.post("/v1/noise/points", files=files, headers={"accept": NPY})


@pytest.mark.parametrize("mode", ["planar", "solid", "surface"])
def test_json_and_npy_bodies_give_the_same_values(client, mode):
    dim = 2 if mode == "planar" else 3
    p = rng_points(300, dim, seed=1)
    arrays = {"points": p}
    if mode == "surface":
        n = rng_points(300, 3, seed=2)
        arrays["normals"] = n / np.linalg.norm(n, axis=1, keepdims=True)
    body = {"noise": NOISE, "mode": mode, **{k: v.tolist() for k, v in arrays.items()}}
    r = client.post("/v1/noise/points", json=body)
    assert r.status_code == 200, r.text
    values = np.asarray(r.json()["values"])
    assert values.shape == (300,) and np.isfinite(values).all() and values.std() > 0
    r2 = post_npy(client, {"noise": NOISE, "mode": mode}, **arrays)
    assert r2.status_code == 200, r2.text
    assert r2.headers["content-type"] == NPY
    got = from_npy(r2.content)
    assert got.dtype == np.float32 and got.shape == (300,)
    np.testing.assert_array_equal(got, values.astype(np.float32))


def test_period_repeats_values(client):
    noise = {**NOISE, "period": [1.0, 2.0, 0.5]}
    p = rng_points(200, 3, seed=4)
    shifted = p + np.array([3.0, -2.0, 1.5])  # whole periods along each axis
    got = []
    for pts in (p, shifted):
        r = client.post("/v1/noise/points", json={"noise": noise, "points": pts.tolist()})
        assert r.status_code == 200, r.text
        got.append(np.asarray(r.json()["values"]))
    np.testing.assert_allclose(got[1], got[0], atol=2e-4 * got[0].std())
    assert got[0].std() > 0


def test_seed_changes_values_and_variance_matches_the_spectrum(client, info):
    """Sample variance of unfiltered noise at far-apart points vs the analytic variance.

    The points are ~1000 periods apart, so the values are nearly independent samples:
    the sample variance's standard error is sqrt((m4 - s^4) / N), estimated from the
    samples, and the tolerance is 5 of them (about 3 % with 40000 points); two seeds are
    uncorrelated within 5 / sqrt(N)."""
    noise = {**NOISE, "impulses": 32.0, "filter": False}
    n = min(40_000, info["limits"]["max_points"])
    p = rng_points(n, 3, seed=5, scale=200.0 * (n / 4000) ** (1 / 3))
    vals = {}
    for seed in (3, 4):
        r = post_npy(client, {"noise": {**noise, "seed": seed}}, points=p)
        assert r.status_code == 200, r.text
        vals[seed] = from_npy(r.content).astype(np.float64)
    assert abs(np.corrcoef(vals[3], vals[4])[0, 1]) < 5.0 / np.sqrt(n)
    r = client.post("/v1/spectrum", json={"noise": noise, "mode": "solid", "size": 3})
    assert r.status_code == 200, r.text
    analytic = r.json()["variance_truncated"]
    for v in vals.values():
        d = v - v.mean()
        var = np.mean(d * d)
        error = np.sqrt((np.mean(d**4) - var * var) / n)
        assert abs(var - analytic) < 5.0 * error, (var, analytic, error)
        assert 5.0 * error < 0.05 * analytic  # the test can tell a 5 % error


def test_footprint_filters_away_variance(client):
    p = rng_points(2000, 3, seed=6, scale=50.0)
    wide = np.tile(np.eye(3)[:, :2] * (2.0 / NOISE["frequency"]), (len(p), 1, 1))
    r0 = post_npy(client, {"noise": NOISE}, points=p)
    r1 = post_npy(client, {"noise": NOISE}, points=p, footprint=wide)
    assert r0.status_code == r1.status_code == 200, (r0.text, r1.text)
    v0, v1 = from_npy(r0.content), from_npy(r1.content)
    assert v1.var() < 0.05 * v0.var()


def test_empty_point_list(client):
    r = client.post("/v1/noise/points", json={"noise": NOISE, "points": []})
    assert r.status_code == 200 and r.json() == {"values": []}


@pytest.mark.parametrize(
    ("body", "field"),
    [
        ({"noise": {"frequency": -1.0}, "points": [[0, 0, 0]]}, "noise.frequency"),
        ({"noise": {"bogus": 1}, "points": [[0, 0, 0]]}, "noise.bogus"),
        ({"noise": {"spectrum": "plaid"}, "points": [[0, 0, 0]]}, "noise.spectrum"),
        ({"mode": "cubist", "points": [[0, 0, 0]]}, "mode"),
        ({"points": [[0, 0]]}, "points"),
        ({"points": [[0, 0, 0], [1, 2]]}, "points"),
        ({"mode": "surface", "points": [[0, 0, 0]]}, "normals"),
        ({"points": [[0, 0, 0]], "footprint": [[[1, 0]]]}, "footprint"),
    ],
)
def test_bad_input_is_a_422_naming_the_field(client, body, field):
    assert_problem(client.post("/v1/noise/points", json=body), 422, field)


def test_nan_is_refused(client):
    text = '{"points": [[NaN, 0, 0]]}'
    r = client.post("/v1/noise/points", content=text, headers={"content-type": "application/json"})
    assert_problem(r, 422)
    r = post_npy(client, {"noise": NOISE}, points=np.array([[np.nan, 0.0, 0.0]]))
    assert_problem(r, 422, "points")


def test_wrong_content_type_is_a_415(client):
    r = client.post("/v1/noise/points", content=b"1,2,3", headers={"content-type": "text/csv"})
    assert r.status_code == 415 and r.headers["content-type"].startswith("application/problem")


def test_points_limit_is_a_413(client, info):
    limit = info["limits"]["max_points"]
    if (limit + 1) * 24 > min(info["limits"]["max_body_bytes"], 64 * 1024 * 1024):
        pytest.skip(f"max_points={limit}: too many points to send in a test")
    r = post_npy(client, {"noise": NOISE}, points=np.zeros((limit + 1, 3), np.float64))
    assert_problem(r, 413, "points")


def test_body_limits_are_413s(client, info):
    json_limit = info["limits"]["max_json_bytes"]
    body_limit = info["limits"]["max_body_bytes"]
    if body_limit > 64 * 1024 * 1024:
        pytest.skip(f"max_body_bytes={body_limit}: too large a body to send in a test")
    text = '{"points": [' + ",".join(["[0.5,0.5,0.5]"] * (json_limit // 13 + 1)) + "]}"
    r = client.post("/v1/noise/points", content=text, headers={"content-type": "application/json"})
    assert_problem(r, 413, "body")
    big = np.zeros((body_limit // 24 + 1, 3), np.float64)
    assert_problem(post_npy(client, {"noise": NOISE}, points=big), 413, "body")

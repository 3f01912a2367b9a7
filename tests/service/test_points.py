"""POST /v1/noise/points: values equal to the core's, JSON and .npy, and every error class."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest
from svc_helpers import app_client, assert_problem, from_npy, npy, rng_points

import warp_kernels
from warp_kernels import Fractal, GaborNoise, PerlinNoise, WaveletNoise

NOISE = {"frequency": 3.0, "impulses": 8.0, "seed": 7}


def core(device, points, **kw):
    normals = kw.pop("normals", None)
    footprint = kw.pop("footprint", None)
    mode = kw.pop("mode", "solid")
    return GaborNoise(**{**NOISE, **kw}).evaluate(
        points, normals=normals, footprint=footprint, mode=mode, device=device
    )


def post_json(client, body, **headers):
    return client.post("/v1/noise/points", json=body, headers=headers)


def test_solid_json_equals_core(client, device):
    p = rng_points(200)
    r = post_json(client, {"noise": NOISE, "mode": "solid", "points": p.tolist()})
    assert r.status_code == 200, r.text
    values = np.asarray(r.json()["values"], dtype=np.float32)
    np.testing.assert_array_equal(values, core(device, p))
    assert values.std() > 0.1  # not a constant


def test_planar_and_surface_filtered_equal_core(client, device):
    p2 = rng_points(100, 2, seed=1)
    j2 = np.tile(np.diag([0.03, 0.05]), (100, 1, 1))
    body = {"noise": NOISE, "mode": "planar", "points": p2.tolist(), "footprint": j2.tolist()}
    r = post_json(client, body)
    assert r.status_code == 200, r.text
    np.testing.assert_array_equal(
        np.float32(r.json()["values"]), core(device, p2, mode="planar", footprint=j2)
    )

    p3 = rng_points(100, 3, seed=2)
    n3 = rng_points(100, 3, seed=3)
    j3 = np.tile(0.04 * np.eye(3)[:, :2], (100, 1, 1))
    body = {
        "noise": NOISE,
        "mode": "surface",
        "points": p3.tolist(),
        "normals": n3.tolist(),
        "footprint": j3.tolist(),
    }
    r = post_json(client, body)
    assert r.status_code == 200, r.text
    np.testing.assert_array_equal(
        np.float32(r.json()["values"]), core(device, p3, mode="surface", normals=n3, footprint=j3)
    )


def test_filter_false_ignores_the_footprint(client, device):
    p = rng_points(80, seed=4)
    j = np.tile(0.2 * np.eye(3)[:, :2], (80, 1, 1))
    body = {"noise": {**NOISE, "filter": False}, "points": p.tolist(), "footprint": j.tolist()}
    r = post_json(client, body)
    np.testing.assert_array_equal(np.float32(r.json()["values"]), core(device, p))
    filtered = core(device, p, footprint=j)
    assert np.abs(filtered - core(device, p)).max() > 1e-3  # the footprint would have mattered


def test_multipart_npy_in_and_out(client, device):
    p = rng_points(300, seed=5).astype(np.float32)
    r = client.post(
        "/v1/noise/points",
        data={"params": json.dumps({"noise": NOISE, "mode": "solid"})},
        files={"points": ("p.npy", npy(p), "application/x-npy")},
        headers={"accept": "application/x-npy"},
    )
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "application/x-npy"
    values = from_npy(r.content)
    assert values.dtype == np.float32 and values.shape == (300,)
    np.testing.assert_array_equal(values, core(device, p))


def test_multipart_surface_with_normals_and_footprint(client, device):
    p = rng_points(64, seed=6)
    n = rng_points(64, seed=7)
    j = np.tile(0.03 * np.eye(3)[:, :2], (64, 1, 1))
    r = client.post(
        "/v1/noise/points",
        data={"params": json.dumps({"noise": NOISE, "mode": "surface"})},
        files={
            "points": ("p.npy", npy(p)),
            "normals": ("n.npy", npy(n)),
            "footprint": ("j.npy", npy(j)),
        },
    )
    assert r.status_code == 200, r.text
    np.testing.assert_array_equal(
        np.float32(r.json()["values"]), core(device, p, mode="surface", normals=n, footprint=j)
    )


def test_octaves_are_the_cores_fractal_sum(client, device):
    p = rng_points(100, seed=8)
    j = np.tile(0.01 * np.eye(3)[:, :2], (100, 1, 1))
    noise = {**NOISE, "octaves": 3, "lacunarity": 2.5, "gain": 0.6}
    r = post_json(client, {"noise": noise, "points": p.tolist(), "footprint": j.tolist()})
    assert r.status_code == 200, r.text
    fractal = Fractal(GaborNoise(**NOISE), octaves=3, lacunarity=2.5, gain=0.6)
    got = np.float32(r.json()["values"])
    np.testing.assert_array_equal(got, fractal.evaluate(p, footprint=j, device=device))
    # and that is sum_k gain^k octave_k, octave k at F0 L^k with seed + k
    layers = [core(device, p, footprint=j, frequency=3.0 * 2.5**k, seed=7 + k) for k in range(3)]
    by_hand = sum(0.6**k * layers[k].astype(np.float64) for k in range(3))
    np.testing.assert_allclose(got, by_hand, atol=1e-6)


def test_scale_offset_transform_moves_points_into_noise_space(client, device):
    p = rng_points(100, seed=9)
    tr = {"scale": [2.0, 0.5, 3.0], "offset": [1.0, -2.0, 0.25]}
    r = post_json(client, {"noise": {**NOISE, "transform": tr}, "points": p.tolist()})
    assert r.status_code == 200, r.text
    want = core(device, p * np.array([2.0, 0.5, 3.0]) + np.array([1.0, -2.0, 0.25]))
    np.testing.assert_allclose(np.float32(r.json()["values"]), want, atol=1e-6)


def test_tiny_scales_are_not_singular(client, device):
    """An Earth-sized model (metres) scaled by 3e-10 into noise space: the singular test is
    relative to the transform's size, so tiny uniform or matrix scales work; a rank-deficient
    matrix is still refused."""
    p = 6.4e6 * rng_points(50, seed=12)
    s = 3e-10
    want = core(device, p * s)
    for tr in ({"scale": s}, {"matrix": (np.diag([s, s, s, 1.0])).tolist()}):
        r = post_json(client, {"noise": {**NOISE, "transform": tr}, "points": p.tolist()})
        assert r.status_code == 200, (tr, r.text)
        np.testing.assert_allclose(np.float32(r.json()["values"]), want, atol=1e-6)
    # a tiny scale along one axis only: anisotropic, but still invertible
    tr = {"scale": [1e-10, 1.0, 1.0]}
    r = post_json(client, {"noise": {**NOISE, "transform": tr}, "points": p[:5].tolist()})
    assert r.status_code == 200, r.text
    flat = [[1e-10, 0, 0, 0], [0, 1e-10, 0, 0], [2e-10, 2e-10, 0, 0], [0, 0, 0, 1]]
    r = post_json(client, {"noise": {**NOISE, "transform": {"matrix": flat}}, "points": p.tolist()})
    assert_problem(r, 422, "noise.transform.matrix")


def test_matrix_transform_maps_normals_by_inverse_transpose(client, device):
    p = rng_points(100, seed=10)
    nrm = np.tile([1.0, 1.0, 1.0], (100, 1)) / np.sqrt(3)
    j = np.tile(0.02 * np.eye(3)[:, :2], (100, 1, 1))
    c, s = np.cos(0.4), np.sin(0.4)
    a = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ np.diag([1.0, 1.0, 4.0])
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = a, [0.5, 0.0, -1.0]
    body = {
        "noise": {**NOISE, "transform": {"matrix": m.tolist()}},
        "mode": "surface",
        "points": p.tolist(),
        "normals": nrm.tolist(),
        "footprint": j.tolist(),
    }
    r = post_json(client, body)
    assert r.status_code == 200, r.text
    n_noise = nrm @ np.linalg.inv(a)  # A^-T n, as rows
    n_noise /= np.linalg.norm(n_noise, axis=1, keepdims=True)
    want = core(device, p @ a.T + m[:3, 3], mode="surface", normals=n_noise, footprint=a @ j)
    got = np.float32(r.json()["values"])
    np.testing.assert_allclose(got, want, atol=2e-4)
    wrong = core(device, p @ a.T + m[:3, 3], mode="surface", normals=nrm @ a.T, footprint=a @ j)
    assert np.abs(got - wrong).max() > 1e-2  # transforming normals like points differs


@pytest.mark.parametrize("kind", ["perlin", "wavelet"])
def test_baseline_noises_equal_the_core(client, device, kind):
    cls = {"perlin": PerlinNoise, "wavelet": WaveletNoise}[kind]
    p = rng_points(150, seed=12)
    j = np.tile(0.05 * np.eye(3)[:, :2], (150, 1, 1))
    noise = {"type": kind, "frequency": 5.0, "seed": 3, "octaves": 3, "gain": 0.6}
    r = post_json(client, {"noise": noise, "points": p.tolist(), "footprint": j.tolist()})
    assert r.status_code == 200, r.text
    want = cls(frequency=5.0, seed=3, octaves=3, gain=0.6).evaluate(p, footprint=j, device=device)
    np.testing.assert_array_equal(np.float32(r.json()["values"]), want)
    assert want.std() > 0.01
    r = post_json(client, {"noise": {"type": kind, "bandwidth": 2.0}, "points": [[0, 0, 0]]})
    assert "not a parameter" in assert_problem(r, 422, "noise.bandwidth")["detail"]


def test_wavelet_tile_size_reaches_the_core(client, device):
    p = rng_points(50, seed=13)
    noise = {"type": "wavelet", "frequency": 3.0, "tile_size": 16}
    r = post_json(client, {"noise": noise, "points": p.tolist()})
    want = WaveletNoise(frequency=3.0, tile_size=16).evaluate(p, device=device)
    np.testing.assert_array_equal(np.float32(r.json()["values"]), want)
    r = post_json(client, {"noise": {**noise, "tile_size": 15}, "points": p.tolist()})
    assert_problem(r, 422, "noise.tile_size")
    r = post_json(client, {"noise": {"tile_size": 16}, "points": p.tolist()})
    assert_problem(r, 422, "noise.tile_size")  # gabor noise has no tile


def test_a_type_the_core_lacks_is_not_available(client, monkeypatch):
    monkeypatch.delattr(warp_kernels, "WaveletNoise")
    r = post_json(client, {"noise": {"type": "wavelet"}, "points": [[0, 0, 0]]})
    body = assert_problem(r, 422, "noise.type")
    assert "not available" in body["detail"]
    assert client.get("/v1/info").json()["noise_types"] == ["gabor", "perlin"]


@pytest.mark.parametrize(
    ("body", "field"),
    [
        ({"noise": {"frequency": -1}, "points": [[0, 0, 0]]}, "noise.frequency"),
        ({"noise": {"bandwidth": 9}, "points": [[0, 0, 0]]}, "noise.bandwidth"),
        ({"noise": {"truncation": 1.5}, "points": [[0, 0, 0]]}, "noise.truncation"),
        ({"noise": {"spectrum": "pink"}, "points": [[0, 0, 0]]}, "noise.spectrum"),
        ({"noise": {"direction": [0, 0, 0]}, "points": [[0, 0, 0]]}, "noise.direction"),
        ({"noise": {"seed": -1}, "points": [[0, 0, 0]]}, "noise.seed"),
        ({"noise": {"period": [1, 0]}, "points": [[0, 0, 0]]}, "noise.period"),
        ({"noise": {"bogus": 1}, "points": [[0, 0, 0]]}, "noise.bogus"),
        ({"noise": {"octaves": 0}, "points": [[0, 0, 0]]}, "noise.octaves"),
        ({"noise": {"octaves": 12}, "points": [[0, 0, 0]]}, "noise.octaves"),
        ({"noise": {"impulses": 100}, "points": [[0, 0, 0]]}, "noise.impulses"),
        ({"noise": {"transform": {"scale": 0}}, "points": [[0, 0, 0]]}, "noise.transform.scale"),
        (
            {"noise": {"transform": {"matrix": [[1, 0, 0, 0]] * 4}}, "points": [[0, 0, 0]]},
            "noise.transform.matrix",
        ),
        ({"mode": "volume", "points": [[0, 0, 0]]}, "mode"),
        ({"points": [[0, 0]]}, "points"),
        ({"points": [[0, 0, 0], [1, 2]]}, "points"),
        ({"points": [[0, 0, "x"]]}, "points.0.2"),
        ({"points": [[0, 0, 0]], "normals": [[0, 0, 1], [0, 1, 0]]}, "normals"),
        ({"mode": "surface", "points": [[0, 0, 0]]}, "normals"),
        ({"mode": "surface", "points": [[0, 0, 0]], "normals": [[0, 0, 0]]}, "normals"),
        ({"points": [[0, 0, 0]], "footprint": [[[1, 0], [0, 1]]]}, "footprint"),
        ({"noise": {}}, "points"),
    ],
)
def test_bad_input_is_422_naming_the_field(client, body, field):
    assert_problem(post_json(client, body), 422, field)


def test_core_value_errors_are_422_naming_the_field(client):
    # only the core knows this one: planar noise needs a direction with an x or y part
    noise = {"spectrum": "anisotropic", "direction": [0.0, 0.0, 1.0]}
    r = post_json(client, {"noise": noise, "mode": "planar", "points": [[0.0, 0.0]]})
    body = assert_problem(r, 422, "noise.direction")
    assert body["detail"].startswith("direction: planar mode")


def test_nan_and_infinity_are_refused(client):
    for literal in ("NaN", "Infinity", "-Infinity"):
        raw = '{"points": [[0, 0, ' + literal + "]]}"
        r = client.post(
            "/v1/noise/points", content=raw, headers={"content-type": "application/json"}
        )
        assert_problem(r, 422, "points.0.2")
    raw = '{"noise": {"frequency": NaN}, "points": [[0, 0, 0]]}'
    r = client.post("/v1/noise/points", content=raw, headers={"content-type": "application/json"})
    assert_problem(r, 422, "noise.frequency")
    bad = rng_points(10)
    bad[3, 1] = np.inf
    r = client.post("/v1/noise/points", files={"points": ("p.npy", npy(bad))})
    assert_problem(r, 422, "points")


def test_bad_json_bad_npy_and_media_type(client, device):
    r = client.post(
        "/v1/noise/points", content=b'{"points": [[0,', headers={"content-type": "application/json"}
    )
    assert_problem(r, 422, "body")
    r = client.post("/v1/noise/points", content=b"0 0 0", headers={"content-type": "text/csv"})
    assert_problem(r, 415, "content-type")
    r = client.post("/v1/noise/points", files={"points": ("p.npy", b"\x93NUMPY garbage")})
    assert_problem(r, 422, "points")
    buf = io.BytesIO()  # an object array needs pickle: refused, never unpickled
    np.save(buf, np.array([object()], dtype=object), allow_pickle=True)
    r = client.post("/v1/noise/points", files={"points": ("p.npy", buf.getvalue())})
    assert_problem(r, 422, "points")
    r = client.post("/v1/noise/points", data={"params": "{not json"}, files={"points": ("p", b"")})
    assert_problem(r, 422, "params")
    r = client.post(
        "/v1/noise/points",
        data={"params": json.dumps({"mode": "solid"})},
        files={"normals": ("n.npy", npy(rng_points(3)))},
    )
    assert_problem(r, 422, "points")
    r = client.post(
        "/v1/noise/points",
        data={"params": json.dumps({"mode": "solid", "points": [[0, 0, 0]]})},
        files={"points": ("p.npy", npy(rng_points(3)))},
    )
    assert_problem(r, 422, "points")  # arrays travel as parts, not inside params
    # after all that, the server still answers correctly
    p = rng_points(20, seed=11)
    r = post_json(client, {"noise": NOISE, "points": p.tolist()})
    np.testing.assert_array_equal(np.float32(r.json()["values"]), core(device, p))


def test_count_and_body_limits_are_413():
    with app_client(max_points=10_000, max_json_bytes=2048) as c:
        p = rng_points(100)
        r = c.post("/v1/noise/points", json={"points": p.tolist()})
        assert "npy" in assert_problem(r, 413, "body")["detail"]
        r = c.post("/v1/noise/points", files={"points": ("p.npy", npy(p))})  # same, binary
        np.testing.assert_array_equal(
            np.float32(r.json()["values"]), GaborNoise().evaluate(p, device="cpu")
        )
    with app_client(max_points=50, max_body_bytes=4096) as c:
        r = c.post("/v1/noise/points", json={"points": rng_points(51).tolist()})
        assert_problem(r, 413, "points")
        r = c.post("/v1/noise/points", files={"points": ("p.npy", npy(rng_points(51)))})
        assert_problem(r, 413, "points")
        big = json.dumps({"points": rng_points(200).tolist()}).encode()
        assert len(big) > 4096
        r = c.post("/v1/noise/points", content=big, headers={"content-type": "application/json"})
        assert_problem(r, 413, "body")

        def chunks():  # no Content-Length: the limit counts the stream
            for k in range(0, len(big), 1000):
                yield big[k : k + 1000]

        r = c.post(
            "/v1/noise/points", content=chunks(), headers={"content-type": "application/json"}
        )
        assert_problem(r, 413, "body")
        p = rng_points(50)
        r = c.post("/v1/noise/points", files={"points": ("p.npy", npy(p))})
        assert r.status_code == 200
        np.testing.assert_array_equal(
            np.float32(r.json()["values"]), GaborNoise().evaluate(p, device="cpu")
        )


def test_random_odd_bodies_are_answered_never_500(client):
    """Seeded random JSON: every answer is a 200 or a 4xx problem+json, never a 500."""
    rng = np.random.default_rng(42)
    atoms = [
        None,
        True,
        0,
        -1,
        1e308,
        2**70,
        "",
        "x",
        "solid",
        "planar",
        [],
        {},
        [1, 2, 3],
        [[1, 2, 3]],
        [[[1, 0], [0, 1], [0, 0]]],
        0.5,
        17,
    ]
    keys = [
        "noise",
        "mode",
        "points",
        "normals",
        "footprint",
        "frequency",
        "bandwidth",
        "impulses",
        "spectrum",
        "direction",
        "angle",
        "seed",
        "period",
        "octaves",
        "lacunarity",
        "gain",
        "filter",
        "transform",
        "type",
        "scale",
        "offset",
        "matrix",
    ]

    def rand(depth=0):
        r = rng.random()
        if depth > 2 or r < 0.5:
            return atoms[rng.integers(len(atoms))]
        if r < 0.8:
            return {keys[rng.integers(len(keys))]: rand(depth + 1) for _ in range(rng.integers(4))}
        return [rand(depth + 1) for _ in range(rng.integers(3))]

    for _ in range(200):
        body = rand()
        if isinstance(body, dict):
            body.setdefault("points", [[0.1, 0.2, 0.3]])
        r = client.post("/v1/noise/points", json=body)
        assert r.status_code == 200 or (
            400 <= r.status_code < 500
            and r.headers["content-type"].startswith("application/problem+json")
        ), (body, r.status_code, r.text)


POINTS_STAGES = {"upload", "parse", "check", "evaluate", "encode", "request"}


@pytest.mark.parametrize("body", ["json", "multipart", "npy"])
def test_points_answers_carry_their_stage_timings(client, body):
    """`X-Gabortex-Timings` on a points answer, as on a render's: JSON seconds per stage,
    each a non-negative number; the stages run one after the other within the request."""
    p = rng_points(300)
    params = {"noise": NOISE, "mode": "solid"}
    accept = {"accept": "application/x-npy"}
    if body == "json":
        r = post_json(client, {**params, "points": p.tolist()})
    elif body == "multipart":
        r = client.post(
            "/v1/noise/points",
            data={"params": json.dumps(params)},
            files={"points": ("p.npy", npy(p), "application/x-npy")},
            headers=accept,
        )
    else:
        r = client.post(
            "/v1/noise/points",
            content=npy(p),
            params={"params": json.dumps(params)},
            headers={**accept, "content-type": "application/x-npy"},
        )
    assert r.status_code == 200, r.text
    timings = json.loads(r.headers["x-gabortex-timings"])
    assert set(timings) == POINTS_STAGES
    for stage, seconds in timings.items():
        assert isinstance(seconds, float) and 0.0 <= seconds < float("inf"), (stage, seconds)
    stages = sum(v for k, v in timings.items() if k != "request")
    assert stages <= timings["request"] + 1e-5  # (each is rounded to 1 us)
    assert timings["evaluate"] > 0.0  # the points were evaluated in that stage


def test_a_refused_points_body_carries_no_timings(client):
    r = post_json(client, {"noise": NOISE, "points": [[0.0, 0.0]]})
    assert_problem(r, 422, "points")
    assert "x-gabortex-timings" not in r.headers

"""A long raw .npy body of `POST /v1/noise/points` evaluated part by part while the rest of
it arrives (`part_points`): the same values as the body read whole, each part's values
tested, the plan made on the first part, and a body that stops ending the parts it
started; over a real socket, the first part is evaluated before the body's end is sent."""

from __future__ import annotations

import asyncio
import contextlib
import json
import socket
import threading
import time

import httpx
import numpy as np
import pytest
import uvicorn
from svc_helpers import DEVICES, app_client, assert_problem, from_npy, npy, rng_points

from service.config import Settings
from service.edge.connections import protocol_class
from service.main import create_app
from service.routes import noise as noise_route
from warp_kernels import GaborNoise

NOISE = {"frequency": 3.0, "impulses": 8.0, "seed": 7}
NPY = "application/x-npy"
PART = 1024  # points per part (the least there is): bodies of a few thousand come in several


@pytest.fixture(scope="module", params=DEVICES)
def device(request) -> str:
    return request.param


@pytest.fixture(scope="module")
def client(device):
    with app_client(device=device, part_points=PART) as c:
        yield c


@pytest.fixture(scope="module")
def whole(device):
    """The same app reading every body to its end first."""
    with app_client(device=device, part_points=0) as c:
        yield c


def post_raw(client, body: bytes, params, accept=NPY):
    return client.post(
        "/v1/noise/points",
        content=body,
        params={"params": json.dumps(params)},
        headers={"content-type": NPY, "accept": accept},
    )


def records(**fields) -> np.ndarray:
    first = next(iter(fields.values()))
    dtype = [(k, v.dtype, v.shape[1:]) for k, v in fields.items()]
    out = np.zeros(len(first), dtype=dtype)
    for k, v in fields.items():
        out[k] = v
    return out


def footprints(n: int, dim: int = 3, seed: int = 1) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-0.05, 0.05, (n, dim, 2)).astype(np.float32)


@pytest.fixture
def parts_seen(monkeypatch):
    """The (start, stop) of every part whose values the route tested."""
    seen: list[tuple[int, int]] = []
    checked = noise_route._checked_values

    def spy(arr, points, normals, footprint, a, b):
        seen.append((a, b))
        return checked(arr, points, normals, footprint, a, b)

    monkeypatch.setattr(noise_route, "_checked_values", spy)
    return seen


@pytest.mark.parametrize("mode", ["solid", "surface", "planar"])
def test_parts_give_the_values_of_the_whole_body_and_the_core(
    client, whole, device, mode, parts_seen
):
    dim = 2 if mode == "planar" else 3
    n = 4 * PART + 321  # a last part shorter than the others
    p = rng_points(n, dim, seed=2).astype(np.float32)
    j = footprints(n, dim)
    fields = {"points": p, "footprint": j}
    if mode == "surface":
        fields["normals"] = rng_points(n, 3, seed=3).astype(np.float32)
    body, params = npy(records(**fields)), {"noise": NOISE, "mode": mode}
    r = post_raw(client, body, params)
    assert r.status_code == 200, r.text
    values = from_npy(r.content)
    assert parts_seen == [(k, min(n, k + PART)) for k in range(0, n, PART)]
    want = GaborNoise(**NOISE).evaluate(
        p, normals=fields.get("normals"), footprint=j, mode=mode, device=device
    )
    np.testing.assert_array_equal(values, want)
    assert values.std() > 0.05
    np.testing.assert_array_equal(from_npy(post_raw(whole, body, params).content), values)
    stages = json.loads(r.headers["x-gabortex-timings"])
    assert {"upload", "parse", "check", "evaluate", "encode", "request"} <= set(stages)
    assert stages["request"] >= stages["evaluate"] > 0


def test_plain_points_a_vector_output_and_json(client, device, parts_seen):
    """A plain (N, 3) body and the gradient's (N, 3) rows come in parts too."""
    p = rng_points(3 * PART + 5, seed=8)
    params = {"noise": NOISE, "mode": "solid", "output": "gradient"}
    r = post_raw(client, npy(p), params, accept="application/json")
    assert r.status_code == 200, r.text
    assert len(parts_seen) == 4
    want = GaborNoise(**NOISE).evaluate(p, mode="solid", device=device, output="gradient")
    np.testing.assert_array_equal(np.float32(r.json()["values"]), want)


def test_fortran_order_and_short_bodies_are_read_whole(client, device, parts_seen):
    """Fortran-ordered rows do not arrive one after another, and a body of at most one
    part gains nothing: both are read to their end first, with the same values."""
    p = np.asfortranarray(rng_points(3 * PART, seed=9))
    r = post_raw(client, npy(p), {"noise": NOISE})
    assert r.status_code == 200, r.text
    want = GaborNoise(**NOISE).evaluate(np.ascontiguousarray(p), mode="solid", device=device)
    np.testing.assert_array_equal(from_npy(r.content), want)
    r = post_raw(client, npy(rng_points(PART)), {"noise": NOISE})
    assert r.status_code == 200, r.text
    assert parts_seen == []  # neither came in parts


def test_a_bad_value_in_a_later_part_is_a_422_naming_its_array(client, parts_seen):
    n = 5 * PART
    p, j = rng_points(n, seed=4).astype(np.float32), footprints(n)
    bad = j.copy()
    bad[4 * PART + 17, 1, 0] = np.nan
    params = {"noise": NOISE, "mode": "solid"}
    assert_problem(
        post_raw(client, npy(records(points=p, footprint=bad)), params), 422, "footprint"
    )
    assert parts_seen[-1][0] == 4 * PART  # found in the part that holds it
    far = p.astype(np.float64)
    far[3 * PART + 2, 0] = 1e300
    assert_problem(post_raw(client, npy(far), params), 422, "points")
    mixed = records(points=p, normals=rng_points(n).astype(np.float64))  # two dtypes
    mixed["normals"][2 * PART + 1] = np.inf
    assert_problem(post_raw(client, npy(mixed), params), 422, "normals")
    r = post_raw(client, npy(records(points=p, footprint=j)), params)  # still serving
    assert r.status_code == 200, r.text


def test_the_plan_is_made_on_the_first_part_and_refuses_before_the_rest(device, parts_seen):
    """Over the budget: a 413 naming points, from the probe of the first part's rows, for
    the whole body's count; no other part is tested or evaluated."""
    costly = {"noise": {**NOISE, "impulses": 32.0, "octaves": 4}, "mode": "solid"}
    p = rng_points(200 * PART, seed=5).astype(np.float32)
    j = np.full((len(p), 3, 2), 0.2, np.float32)  # wide footprints over many cells
    body = npy(records(points=p, footprint=j))
    with app_client(device=device, part_points=PART, work_budget_s=0.05) as c:
        problem = assert_problem(post_raw(c, body, costly), 413, "points")
        assert problem["type"].endswith("too-costly") and f"{len(p)} points" in problem["detail"]
        assert parts_seen == [(0, PART)]
        r = post_raw(c, npy(rng_points(10)), {"noise": NOISE})
        assert r.status_code == 200, r.text


# -- over a real socket --------------------------------------------------------------------


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def server(device):
    with serve(Settings(device=device, part_points=PART, body_idle_timeout_s=1.0)) as s:
        yield s


@contextlib.contextmanager
def serve(settings: Settings):
    """The app under uvicorn's httptools protocol on a loopback port, in a thread."""
    pytest.importorskip("httptools")
    app = create_app(settings)
    port = free_port()
    config = uvicorn.Config(
        app,
        host="127.0.0.1",
        port=port,
        http=protocol_class(10.0, "httptools"),
        log_level="warning",
        lifespan="on",
    )
    srv = uvicorn.Server(config)
    loop = asyncio.new_event_loop()
    thread = threading.Thread(target=loop.run_until_complete, args=(srv.serve(),), daemon=True)
    thread.start()
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 600  # a cold kernel cache compiles for minutes
    with httpx.Client(base_url=url, timeout=5.0) as probe:
        while time.monotonic() < deadline:
            try:
                if probe.get("/readyz").status_code == 200:
                    break
            except httpx.TransportError:
                pass
            time.sleep(0.1)
    yield app, port, url
    srv.should_exit = True
    thread.join(30)


def request_head(port: int, length: int, params) -> bytes:
    query = httpx.QueryParams({"params": json.dumps(params)})
    return (
        f"POST /v1/noise/points?{query} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n"
        f"Content-Type: {NPY}\r\nAccept: {NPY}\r\nContent-Length: {length}\r\n\r\n"
    ).encode()


def test_the_first_part_is_evaluated_before_the_body_ends(server, device, parts_seen):
    """The client sends 60 % of the body, then waits for the server to have tested the
    first part's values (it has not sent the rest yet), then sends the rest."""
    _, _, url = server
    p = rng_points(5 * PART, seed=11).astype(np.float32)
    body = npy(records(points=p, footprint=footprints(len(p))))
    cut = len(body) * 3 // 5
    early: list[bool] = []

    def pieces():
        yield body[:cut]
        deadline = time.monotonic() + 60
        while not parts_seen and time.monotonic() < deadline:
            time.sleep(0.005)
        early.append(bool(parts_seen))
        yield body[cut:]

    with httpx.Client(timeout=120) as c:
        r = c.post(
            f"{url}/v1/noise/points",
            content=pieces(),
            params={"params": json.dumps({"noise": NOISE})},
            headers={"content-type": NPY, "accept": NPY, "content-length": str(len(body))},
        )
    assert r.status_code == 200, r.text
    assert early == [True]
    want = GaborNoise(**NOISE).evaluate(p, footprint=footprints(len(p)), device=device)
    np.testing.assert_array_equal(from_npy(r.content), want)


@pytest.mark.parametrize("how", ["closed", "stalled"])
def test_a_body_that_stops_ends_its_parts_and_the_server_serves_on(server, how, parts_seen):
    """The client goes (or stalls past the body's idle deadline: a 408) after three parts:
    the parts it started end, their places in the queue are freed, the next request is
    answered."""
    app, port, url = server
    p = rng_points(6 * PART, seed=12).astype(np.float32)
    body = npy(records(points=p, footprint=footprints(len(p))))
    head = request_head(port, len(body), {"noise": NOISE})
    with socket.create_connection(("127.0.0.1", port), timeout=30) as s:
        s.sendall(head + body[: len(body) // 2])
        deadline = time.monotonic() + 60
        while not parts_seen and time.monotonic() < deadline:
            time.sleep(0.005)
        assert parts_seen, "no part was evaluated while the body arrived"
        if how == "stalled":
            answer = s.recv(65536)
            assert answer.startswith(b"HTTP/1.1 408"), answer[:200]
    scheduler = app.state.scheduler
    deadline = time.monotonic() + 60
    while scheduler.admitted and time.monotonic() < deadline:
        time.sleep(0.01)
    assert scheduler.admitted == 0
    assert len(parts_seen) < 6  # the parts after the stop were never evaluated
    with httpx.Client(timeout=60) as c:
        r = c.post(
            f"{url}/v1/noise/points",
            content=npy(rng_points(10)),
            params={"params": json.dumps({"noise": NOISE})},
            headers={"content-type": NPY, "accept": NPY},
        )
    assert r.status_code == 200, r.text


def test_a_part_that_fails_is_answered_while_the_body_still_arrives(device):
    """The first part's probe finds the body over the budget while the client, the first
    part and a little more sent, waits: the answer is that 413 (after the refused body's
    drain gives up on the rest), not the 408 of a body that stalled while the route read
    on."""
    settings = Settings(
        device=device, part_points=PART, body_idle_timeout_s=2.0, work_budget_s=0.01
    )
    costly = {"noise": {**NOISE, "impulses": 32.0, "octaves": 4}}
    p = rng_points(6 * PART, seed=13).astype(np.float32)
    j = np.full((len(p), 3, 2), 0.2, np.float32)
    body = npy(records(points=p, footprint=j))
    with serve(settings) as (_, port, _url):
        head = request_head(port, len(body), costly)
        with socket.create_connection(("127.0.0.1", port), timeout=30) as s:
            s.sendall(head + body[: len(body) // 5])  # 1.2 of its 6 parts
            answer = b""
            while chunk := s.recv(65536):
                answer += chunk
    assert answer.startswith(b"HTTP/1.1 413"), answer[:300]
    assert b"too-costly" in answer

"""Issue item 5: inputs the schema used to accept that ended in a 500 (overflow, division
by zero, recursion) and a client leaving mid-body. Each is a 422 naming the field (or, for
the disconnect, nothing logged or counted as an error)."""

from __future__ import annotations

import json
import socket
import time

import httpx
import pytest
from hostile_helpers import METRICS_KEY, Probe, auth

PROBLEM = "application/problem+json"
P = [[0.1, 0.2, 0.3]]


def strict_json(text: str):
    """json.loads that refuses NaN and infinities (which JSON does not have)."""

    def refuse(name):
        raise AssertionError(f"{name} in a JSON answer")

    return json.loads(text, parse_constant=refuse)


def assert_422(r: httpx.Response, field: str) -> dict:
    assert r.status_code == 422, r.text
    assert r.headers["content-type"].startswith(PROBLEM)
    body = strict_json(r.text)
    fields = [e["field"] for e in body["errors"]]
    assert any(f == field or f.startswith(field + ".") for f in fields), (field, body)
    return body


ITEM5 = {
    "frequency 1e-160": ("/v1/noise/points", {"noise": {"frequency": 1e-160}, "points": P}),
    "frequency 1e-160 texture": ("/v1/texture", {"noise": {"frequency": 1e-160}, "width": 4}),
    "frequency 1e-160 spectrum": ("/v1/spectrum", {"noise": {"frequency": 1e-160}, "size": 5}),
    "bandwidth 1e-300": ("/v1/noise/points", {"noise": {"bandwidth": 1e-300}, "points": P}),
    "bandwidth 1e-300 spectrum": ("/v1/spectrum", {"noise": {"bandwidth": 1e-300}, "size": 5}),
    "period 1e10": ("/v1/noise/points", {"noise": {"period": 1e10}, "points": P}),
    "period [1e12, 1, 1]": ("/v1/noise/points", {"noise": {"period": [1e12, 1, 1]}, "points": P}),
    "period 1e10 octaves": (
        "/v1/noise/points",
        {"noise": {"period": 1e8, "octaves": 8, "lacunarity": 16}, "points": P},
    ),
    "tileable over 1e12": (
        "/v1/texture",
        {"extent": [0, 0, 1e12, 1], "tileable": True, "width": 4, "height": 4},
    ),
    "scale 1e300": ("/v1/noise/points", {"noise": {"transform": {"scale": 1e300}}, "points": P}),
    "matrix 1e300": (
        "/v1/noise/points",
        {
            "noise": {
                "transform": {
                    "matrix": [[1e300, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
                }
            },
            "points": P,
        },
    ),
}
FIELDS5 = {
    "frequency 1e-160": "noise.frequency",
    "frequency 1e-160 texture": "noise.frequency",
    "frequency 1e-160 spectrum": "noise.frequency",
    "bandwidth 1e-300": "noise.bandwidth",
    "bandwidth 1e-300 spectrum": "noise.bandwidth",
    "period 1e10": "noise.period",
    "period [1e12, 1, 1]": "noise.period",
    "period 1e10 octaves": "noise.period",
    "tileable over 1e12": "noise.period",
    "scale 1e300": "noise.transform.scale",
    "matrix 1e300": "noise.transform.matrix",
}


@pytest.mark.parametrize("case", list(ITEM5))
def test_overflowing_parameters_are_422s_naming_the_field(server, a, case):
    path, body = ITEM5[case]
    with httpx.Client(base_url=server.url, timeout=60, headers=a) as c:
        assert_422(c.post(path, json=body), FIELDS5[case])


def test_a_small_max_frequency_is_answered(server, a):
    with httpx.Client(base_url=server.url, timeout=60, headers=a) as c:
        for fmt in ("json", "png"):
            r = c.post("/v1/spectrum", json={"max_frequency": 1e-100, "size": 5, "format": fmt})
            assert r.status_code == 200, r.text
        body = strict_json(c.post("/v1/spectrum", json={"max_frequency": 1e-100, "size": 5}).text)
        assert body["frequencies"][0] == -1e-100 and body["variance"] > 0


def test_deeply_nested_json_is_a_422_everywhere(server, a):
    deep = "[" * 100_000 + "]" * 100_000
    with Probe(server, "item 5: 100 000-deep JSON, 4 routes x 5") as probe:
        with httpx.Client(base_url=server.url, timeout=60, headers=a) as c:
            for _ in range(5):
                for path in ("/v1/noise/points", "/v1/texture", "/v1/spectrum"):
                    r = c.post(path, content=deep, headers={"content-type": "application/json"})
                    assert_422(r, "body")
                r = c.post(
                    "/v1/render",
                    files={"mesh": ("a.ply", b"ply\n")},
                    data={"params": '{"noise": ' + deep + "}"},
                )
                assert_422(r, "params")
    assert probe.health_failures == 0


def _status_counts(c: httpx.Client, route: str) -> dict[str, float]:
    text = c.get("/metrics", headers=auth(METRICS_KEY)).text
    out = {}
    for line in text.splitlines():
        if line.startswith("gabortex_requests_total{") and f'route="{route}"' in line:
            status = line.split('status="')[1].split('"')[0]
            out[status] = out.get(status, 0) + float(line.rsplit(" ", 1)[1])
    return out


def test_a_client_leaving_mid_body_is_no_error(server, a):
    host, port = server.url.removeprefix("http://").split(":")
    n_log = len(server.log)
    with httpx.Client(base_url=server.url, timeout=30) as c:
        before = _status_counts(c, "/v1/noise/points")
        for _ in range(5):
            sock = socket.create_connection((host, int(port)))
            head = (
                "POST /v1/noise/points HTTP/1.1\r\nhost: localhost\r\n"
                "content-type: application/json\r\n"
                f"authorization: {a['authorization']}\r\ncontent-length: 100000\r\n\r\n"
            )
            sock.sendall(head.encode() + b'{"points": [[0.1, 0.2')
            time.sleep(0.05)  # let the server start reading the body
            sock.close()
        deadline = time.monotonic() + 10
        while True:  # the server notices each disconnect on its own time
            after = _status_counts(c, "/v1/noise/points")
            if after.get("499", 0) - before.get("499", 0) >= 5 or time.monotonic() > deadline:
                break
            time.sleep(0.05)
    assert after.get("499", 0) - before.get("499", 0) == 5, (before, after)
    assert after.get("500", 0) == before.get("500", 0)
    new_log = "".join(server.log[n_log:])
    assert "Traceback" not in new_log and "ERROR" not in new_log, new_log

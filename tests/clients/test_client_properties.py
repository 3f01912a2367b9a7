"""The client's properties against a mock transport, over every status, method and keyword:

- only the retryable statuses (429, 503: the request was not taken on) are sent again,
  every other one exactly once, for reads and for work alike;
- Retry-After is what the client waits, on submit and while polling a job;
- a job that failed (but for a full queue, whose work never ran) or was cancelled is
  never submitted again behind the caller's back;
- every keyword of every method reaches the wire, and what reaches the wire is the
  request schema of the service's OpenAPI document, field for field (a parameter added
  to one and not the other fails here).
"""

from __future__ import annotations

import asyncio
import inspect
import json

import gabortex_client as gc
import httpx
import pytest

PROBLEM = "application/problem+json"
PNG = b"\x89PNG\r\n\x1a\nfake"
RETRYABLE = {429, 503}
MESH = b"ply\nfake"


def problem(status: int, headers=None) -> httpx.Response:
    body = {"type": "https://gabortex.invalid/p", "title": "T", "status": status, "detail": "d"}
    return httpx.Response(status, json=body, headers={"content-type": PROBLEM, **(headers or {})})


def job_status(job_id, state, **extra):
    return {
        "id": job_id,
        "kind": "render",
        "state": state,
        "progress": {"done": 0, "total": 1},
        **extra,
    }


def client(handler, **kwargs) -> gc.Client:
    c = gc.Client("http://gt.test", transport=httpx.MockTransport(handler), **kwargs)
    c.slept = []
    c._sleep = c.slept.append
    return c


# -- which statuses are retried --------------------------------------------------------------

STATUSES = [s for s in range(400, 600) if s not in (418,)]


@pytest.mark.parametrize("call", ["info", "points", "render"])
def test_only_retryable_statuses_are_sent_again(call):
    attempts = 3
    for status in STATUSES:
        sent = []

        def handler(request, status=status, sent=sent):
            sent.append(request.method)
            return problem(status)

        with client(handler, retries=gc.Retry(attempts=attempts, backoff=0.0)) as gt:
            with pytest.raises(gc.GabortexError) as info:
                if call == "info":
                    gt.info()
                elif call == "points":
                    gt.points([[0.0, 0.0, 0.0]])
                else:
                    gt.render(MESH)
        assert info.value.status == status
        want = attempts if status in RETRYABLE else 1
        assert len(sent) == want, f"{call}: status {status} sent {len(sent)} times"


# -- Retry-After, on submit and while polling ------------------------------------------------


def polled_job(submit_after: str, poll_after: str):
    """A render whose POST is first refused (429, Retry-After), then a job without an
    event stream, polled twice as running (Retry-After) before it is done."""
    seen = {"posts": 0, "polls": 0}

    def handler(request):
        path = request.url.path
        if request.method == "POST":
            seen["posts"] += 1
            if seen["posts"] == 1:
                return problem(429, {"retry-after": submit_after})
            return httpx.Response(
                202, json=job_status("j1", "queued"), headers={"location": "/v1/jobs/j1"}
            )
        if path.endswith("/events"):
            return problem(404)
        if path.endswith("/result"):
            return httpx.Response(200, content=PNG, headers={"content-type": "image/png"})
        seen["polls"] += 1
        state = "running" if seen["polls"] <= 2 else "done"
        return httpx.Response(
            200, json=job_status("j1", state), headers={"retry-after": poll_after}
        )

    return handler, seen


def test_retry_after_is_waited_on_submit_and_while_polling():
    handler, seen = polled_job("3", "4")
    with client(handler, poll_interval=0.01) as gt:
        assert gt.render(MESH) == PNG
    assert seen["posts"] == 2 and seen["polls"] == 3
    assert gt.slept == [3.0, 4.0, 4.0]


def test_the_async_client_waits_retry_after_too():
    handler, seen = polled_job("2", "1.5")

    async def go():
        slept = []

        async def sleep(s):
            slept.append(s)

        async with gc.AsyncClient(
            "http://gt.test", transport=httpx.MockTransport(handler), poll_interval=0.01
        ) as gt:
            gt._sleep = sleep
            return await gt.render(MESH), slept

    png, slept = asyncio.run(go())
    assert png == PNG and slept == [2.0, 1.5, 1.5]


# -- a failed job is not submitted again -----------------------------------------------------

ENDINGS = [("failed", s) for s in (400, 403, 404, 413, 422, 500, 502, 503, 504, 507)]
ENDINGS += [("cancelled", None), ("expired", None)]


@pytest.mark.parametrize("events", [True, False], ids=["events", "polling"])
@pytest.mark.parametrize("method", ["render", "bake"])
@pytest.mark.parametrize("state, status", ENDINGS, ids=[f"{s}-{c}" for s, c in ENDINGS])
def test_a_job_that_ended_without_a_result_is_not_submitted_again(state, status, method, events):
    posts = []
    error = None if status is None else {"status": status, "title": "T", "detail": "d"}
    final = job_status("j1", state, **({"error": error} if error else {}))

    def handler(request):
        path = request.url.path
        if request.method == "POST":
            posts.append(path)
            return httpx.Response(
                202, json=job_status("j1", "queued"), headers={"location": "/v1/jobs/j1"}
            )
        if path.endswith("/events"):
            if not events:
                return problem(404)
            text = f"event: done\ndata: {json.dumps(final)}\n\n"
            return httpx.Response(200, text=text, headers={"content-type": "text/event-stream"})
        if path.endswith("/result"):
            return problem(status or 410)
        return httpx.Response(200, json=final)

    with client(handler) as gt:
        with pytest.raises(gc.JobError) as info:
            getattr(gt, method)(MESH)
    assert len(posts) == 1, f"{state} {status}: submitted {len(posts)} times"
    assert info.value.status == status


# -- every keyword reaches the wire, and the wire is the schema -----------------------------

# a sample value per keyword (not the default), and the request field it becomes
SAMPLES = {
    "noise": (gc.Noise(frequency=3.0), "noise"),
    "mode": ("solid", "mode"),
    "normals": ([[0.0, 0.0, 1.0]], "normals"),
    "footprint": ([[[0.1, 0.0], [0.0, 0.1], [0.0, 0.0]]], "footprint"),
    "output": ("phase", "output"),
    "up": ("+x", "up"),
    "width": (33, "width"),
    "height": (17, "height"),
    "extent": ([0.0, 0.0, 2.0, 1.0], "extent"),
    "tileable": (True, "tileable"),
    "mipmaps": (True, "mipmaps"),
    "udim": (True, "udim"),
    "format": ("tiff", "format"),
    "bit_depth": (16, "bit_depth"),
    "strength": (0.5, "strength"),
    "frames": (4, "frames"),
    "animation": ("flipbook", "animation"),
    "size": (65, "size"),
    "max_frequency": (7.0, "max_frequency"),
    "dynamic_range": (40.0, "dynamic_range"),
    "camera": (gc.Camera(width=20, height=10), "camera"),
    "spp": (3, "spp"),
    "colormap": (
        {"stops": [{"x": -1, "color": [0, 0, 0]}, {"x": 1, "color": [1, 1, 1]}]},
        "colormap",
    ),
    "light": ({"direction": [0, 1, 0]}, "light"),
    "background": ([0.1, 0.2, 0.3], "background"),
    "quality": (77, "quality"),
    "bump": (0.25, "bump"),
    "as_job": (True, "async"),
    "resolution": (48, "resolution"),
    "padding": (3, "padding"),
    "normal_map": (2.0, "normal_map"),
    "map": ("normal", "map"),
    "material": ({"roughness": {"stops": [{"x": 0, "value": 0.5}]}}, "material"),
    "texture_transform": ({"scale": [4, 4]}, "texture_transform"),
    "compress": ("draco", "compress"),
}
# per method: samples that differ (the vertices' footprint is a radius, its format the answer)
METHOD_SAMPLES = {
    "vertices": {
        "footprint": (0.2, "footprint"),
        "format": ("ply", None),
        "mode": ("solid", "mode"),
    },
    "spectrum": {"format": ("png", "format"), "mode": ("planar", "mode")},
    "points": {"mode": ("surface", "mode")},
    "render": {"mode": ("uv", "mode"), "format": ("exr", "format")},
    "bake": {"format": ("exr", "format")},
}
# keywords that shape the exchange, not the request's fields
CONTROLS = {"transport", "wait", "progress", "timeout", "mesh_format", "glb", "accept"}
ROUTES = {
    "points": "/v1/noise/points",
    "vertices": "/v1/noise/mesh",
    "texture": "/v1/texture",
    "spectrum": "/v1/spectrum",
    "render": "/v1/render",
    "bake": "/v1/bake",
}


@pytest.fixture(scope="module")
def openapi():
    from service.main import create_app  # the service's own document, no server needed

    return create_app().openapi()


def request_fields(spec: dict, path: str) -> set[str]:
    """The fields of a route's request: its JSON body's schema, or its `params` part's."""
    content = spec["paths"][path]["post"]["requestBody"]["content"]
    if "application/json" in content:
        ref = content["application/json"]["schema"]["$ref"]
    else:
        ref = content["multipart/form-data"]["schema"]["properties"]["params"]["$ref"]
    return set(spec["components"]["schemas"][ref.rsplit("/", 1)[-1]]["properties"])


def sent_fields(request: httpx.Request) -> dict:
    """The request's fields: its JSON body, or its multipart `params` part."""
    body = request.read()
    kind = request.headers.get("content-type", "")
    if kind.startswith("application/json"):
        return json.loads(body)
    assert kind.startswith("multipart/form-data"), kind
    boundary = kind.split("boundary=", 1)[1].encode()
    for part in body.split(b"--" + boundary):
        head, _, data = part.partition(b"\r\n\r\n")
        if b'name="params"' in head:
            return json.loads(data.rsplit(b"\r\n", 1)[0])
    raise AssertionError("no params part")


STORED = gc.StoredMesh("m-1", "ply", 10, 3, 1, 1, False, "+z", 0.0, 60.0, 60.0)


class Sent(Exception):
    pass


@pytest.mark.parametrize("method", list(ROUTES))
def test_every_keyword_reaches_the_wire_and_the_wire_is_the_schema(method, openapi):
    captured = []

    def handler(request):
        captured.append(request)
        raise Sent()

    signature = inspect.signature(getattr(gc.Client, method))
    positional = [
        p.name
        for p in signature.parameters.values()
        if p.kind is p.POSITIONAL_OR_KEYWORD and p.name != "self"
    ]
    first = positional[0] if positional and positional[0] in ("points", "mesh") else None
    keywords = [
        p.name
        for p in signature.parameters.values()
        if p.name not in ("self", first) and p.kind is not p.VAR_KEYWORD and p.name not in CONTROLS
    ]
    samples = {**SAMPLES, **METHOD_SAMPLES.get(method, {})}
    unknown = [k for k in keywords if k not in samples]
    assert not unknown, f"{method}: keywords without a sample here (new ones?): {unknown}"
    args = () if first is None else ([[0.0, 0.0, 0.0]] if first == "points" else MESH,)
    kwargs = {k: samples[k][0] for k in keywords}
    if method == "points":
        kwargs["transport"] = "json"
    with client(handler) as gt:
        with pytest.raises(Sent):
            getattr(gt, method)(*args, **kwargs)
    (request,) = captured
    assert request.url.path == ROUTES[method]
    fields = sent_fields(request)
    for k in keywords:
        wire = samples[k][1]
        if wire is None:
            continue
        assert wire in fields, f"{method}({k}=...) did not reach the request"
    if method == "vertices":  # the answer's format is the Accept header
        assert request.headers["accept"] == "application/x-ply"
    # the request with every keyword given is the schema's fields, no more and no fewer
    want = request_fields(openapi, ROUTES[method])
    if first == "points":
        fields.pop("points")
        want.discard("points")
    if first == "mesh":  # a stored mesh's id is the mesh argument (a `StoredMesh`)
        assert "mesh_id" in want
        want.discard("mesh_id")
    assert set(fields) == want, (set(fields) - want, want - set(fields))
    if first == "mesh":  # ... and then the request is JSON with the id among the fields
        captured.clear()
        with client(handler) as gt:
            with pytest.raises(Sent):
                getattr(gt, method)(STORED, **kwargs)
        (request,) = captured
        assert request.headers["content-type"] == "application/json"
        assert sent_fields(request) == {**fields, "mesh_id": STORED.id}

"""The client against httpx.MockTransport: wire formats, errors, retries, jobs, the CLI.

Each handler plays the service's documented answers (problem+json bodies, 202 + job,
server-sent events), so these tests pin what the client sends and how it reads replies,
independently of a running server.
"""

from __future__ import annotations

import asyncio
import email.utils
import inspect
import io
import json
import time

import gabortex_client as gc
import httpx
import numpy as np
import pytest
import trimesh
from gabortex_client import _cli, _wire

PROBLEM = "application/problem+json"


def problem(status: int, detail: str, field: str | None = None, headers=None):
    body = {
        "type": "https://gabortex.invalid/problems/x",
        "title": f"T{status}",
        "status": status,
        "detail": detail,
        "instance": "/x",
    }
    if field:
        body["errors"] = [{"field": field, "message": detail}]
    return httpx.Response(status, json=body, headers={"content-type": PROBLEM, **(headers or {})})


def npy_response(arr):
    return httpx.Response(200, content=_wire.to_npy(arr), headers={"content-type": _wire.NPY})


def client(handler, **kwargs):
    """A Client on a mock transport whose sleeps are recorded, not slept."""
    c = gc.Client("http://gt.test", transport=httpx.MockTransport(handler), **kwargs)
    c.slept = []
    c._sleep = c.slept.append
    return c


def multipart_fields(request: httpx.Request) -> dict[str, bytes]:
    """name -> raw bytes of each part of a multipart body (enough for these tests)."""
    ctype = request.headers["content-type"]
    boundary = ctype.split("boundary=")[1].encode()
    out = {}
    for chunk in request.content.split(b"--" + boundary)[1:-1]:
        head, _, body = chunk.partition(b"\r\n\r\n")
        name = head.split(b'name="')[1].split(b'"')[0].decode()
        out[name] = body[:-2]  # the part's trailing CRLF
    return out


# -- wire formats ----------------------------------------------------------------------------


def test_small_arrays_go_as_json_and_large_ones_as_one_npy():
    seen = []

    def handler(request):
        seen.append(request)
        if request.headers["content-type"].startswith("application/json"):
            n = len(json.loads(request.content)["points"])
            return httpx.Response(200, json={"values": list(np.arange(n, dtype=float))})
        if request.headers["content-type"] == _wire.NPY:
            arr = _wire.from_npy(request.content)
            pts = arr if arr.dtype.names is None else arr["points"]
            return npy_response(
                (pts[:, 0] * (3 if arr.dtype.names is None else 2)).astype(np.float32)
            )
        pts = _wire.from_npy(multipart_fields(request)["points"])
        return npy_response((pts[:, 0] * 5).astype(np.float32))

    with client(handler, npy_threshold=100) as gt:
        small = np.zeros((99, 3))
        np.testing.assert_array_equal(gt.points(small, {"frequency": 3.0}), np.arange(99))
        body = json.loads(seen[0].content)
        assert body["noise"] == {"frequency": 3.0} and body["mode"] == "solid"
        assert seen[0].headers["accept"] == "application/json"

        big = np.random.default_rng(0).uniform(size=(100, 3)).astype(np.float32)
        fp = np.tile(np.eye(3)[:, :2], (100, 1, 1))
        v = gt.points(big, gc.Noise(frequency=2.0, seed=3), footprint=fp)
        assert v.dtype == np.float32
        np.testing.assert_array_equal(v, big[:, 0] * 2)
        # points and footprints: one structured .npy, a field each, dtypes kept
        assert seen[1].headers["content-type"] == "application/x-npy"
        assert seen[1].headers["accept"] == "application/x-npy"
        assert json.loads(seen[1].url.params["params"]) == {
            "noise": {"frequency": 2.0, "seed": 3},
            "mode": "solid",
        }
        records = _wire.from_npy(seen[1].content)
        assert records.dtype.names == ("points", "footprint") and records.shape == (100,)
        assert records.dtype["points"] == np.dtype(("<f4", (3,)))  # float32 kept
        assert records.dtype["footprint"] == np.dtype(("<f8", (3, 2)))
        np.testing.assert_array_equal(records["points"], big)
        np.testing.assert_array_equal(records["footprint"], fp)
        gt.points(small, normals=small, mode="surface", transport="npy")
        assert _wire.from_npy(seen[2].content).dtype.names == ("points", "normals")
        # rows that disagree go as parts: the server says which field is wrong
        v = gt.points(big, normals=small, mode="surface")
        np.testing.assert_array_equal(v, big[:, 0] * 5)
        assert seen.pop().headers["content-type"].startswith("multipart/form-data")
        # points alone: the body is their .npy, the parameters ride in the query
        v = gt.points(big, gc.Noise(seed=4))
        np.testing.assert_array_equal(v, big[:, 0] * 3)
        raw = seen[3]
        assert raw.headers["content-type"] == "application/x-npy"
        assert raw.headers["accept"] == "application/x-npy"
        np.testing.assert_array_equal(_wire.from_npy(raw.content), big)
        assert json.loads(raw.url.params["params"]) == {"noise": {"seed": 4}, "mode": "solid"}
    with pytest.raises(ValueError, match="points"):
        gt.points(np.zeros(3))


def test_a_large_body_goes_whole_with_its_length_in_pieces():
    """Past 1 MiB the sync client hands httpx the body in views of itself (no quadratic
    copies in httpcore's socket writes): one body, its Content-Length, not chunked."""
    seen = []

    def handler(request):
        seen.append(request)
        arr = _wire.from_npy(request.content)
        return npy_response(np.zeros(len(arr), np.float32))

    big = np.random.default_rng(1).uniform(size=(120_000, 3)).astype(np.float32)
    fp = np.zeros((120_000, 3, 2), np.float32)
    with client(handler) as gt:
        gt.points(big, footprint=fp)
    request = seen[0]
    assert len(request.content) > 4 * _wire.PIECE
    assert request.headers["content-length"] == str(len(request.content))
    assert "transfer-encoding" not in request.headers
    records = _wire.from_npy(request.content)
    np.testing.assert_array_equal(records["points"], big)


def test_noise_serialises_only_the_fields_set_and_mirrors_the_server_schema():
    from service.schemas import NoiseParams, Transform

    n = gc.Noise(
        frequency=8, spectrum="anisotropic", direction=(1, 0, 0), transform=gc.Transform(scale=2.0)
    )
    assert n.to_dict() == {
        "frequency": 8,
        "spectrum": "anisotropic",
        "direction": [1, 0, 0],
        "transform": {"scale": 2.0},
    }
    assert NoiseParams.model_validate(n.to_dict()).frequency == 8
    fields = [f for f in gc.Noise.__dataclass_fields__]
    assert fields == list(NoiseParams.model_fields)
    assert list(gc.NoiseDict.__annotations__) == list(NoiseParams.model_fields)
    assert list(gc.Transform.__dataclass_fields__) == list(Transform.model_fields)


def test_typed_parameters_and_method_keywords_follow_the_server_schemas():
    """Every field of each request schema is a keyword of its method (so a new server
    field fails here until the client has it), and the async twin takes the same ones."""
    from service import schemas

    for typed, model in (
        (gc.Camera, schemas.CameraParams),
        (gc.Light, schemas.LightParams),
        (gc.Colormap, schemas.ColormapParams),
    ):
        assert list(typed.__dataclass_fields__) == list(model.model_fields), typed
    # a stored mesh's id travels as the mesh argument (a `StoredMesh`), not a keyword
    renamed = {"run_async": "as_job", "mesh_id": "mesh"}
    for name, model in (
        ("points", schemas.PointsRequest),
        ("vertices", schemas.MeshParams),
        ("texture", schemas.TextureRequest),
        ("spectrum", schemas.SpectrumRequest),
        ("render", schemas.RenderParams),
        ("bake", schemas.BakeParams),
    ):
        keywords = set(inspect.signature(getattr(gc.Client, name)).parameters)
        wanted = {renamed.get(f, f) for f in model.model_fields}
        assert wanted <= keywords, (name, wanted - keywords)
    public = [m for m in vars(gc.Client) if not m.startswith("_") and m != "close"]
    assert set(public) == {
        "points",
        "vertices",
        "texture",
        "spectrum",
        "render",
        "bake",
        "info",
        "health",
        "ready",
        "job",
        "job_result",
        "job_events",
        "cancel_job",
        "wait",
        "store_mesh",
        "stored_meshes",
        "stored_mesh",
        "delete_mesh",
    }
    for name in public:
        sync = inspect.signature(getattr(gc.Client, name)).parameters
        asyn = inspect.signature(getattr(gc.AsyncClient, name)).parameters
        assert list(sync) == list(asyn), name
    assert gc.Colormap.of((-1, (0, 0, 0)), (1, (1, 0.5, 0)), scale=3).to_dict() == {
        "stops": [{"x": -1.0, "color": [0.0, 0.0, 0.0]}, {"x": 1.0, "color": [1.0, 0.5, 0.0]}],
        "scale": 3,
    }
    schemas.ColormapParams.model_validate(gc.Colormap.of((-1, (0, 0, 0)), (1, (1, 1, 1))).to_dict())


def test_meshes_from_paths_bytes_files_and_trimesh(tmp_path):
    box = trimesh.creation.box()
    obj = box.export(file_type="obj").encode()
    ply = box.export(file_type="ply")
    stl = box.export(file_type="stl")
    (tmp_path / "m.obj").write_bytes(obj)
    assert _wire.mesh_part(tmp_path / "m.obj") == ("mesh.obj", obj, "text/plain")
    assert _wire.mesh_part(ply)[0] == "mesh.ply"
    assert _wire.mesh_part(stl)[0] == "mesh.stl"  # binary STL, told by its length
    assert _wire.mesh_part(obj)[0] == "mesh.obj"
    assert _wire.mesh_part(io.BytesIO(obj), "OBJ")[0] == "mesh.obj"
    name, data, _ = _wire.mesh_part(box)
    assert name == "mesh.ply" and data.startswith(b"ply")
    assert _wire.mesh_part(trimesh.Scene(box))[1][:4] == b"glTF"
    with pytest.raises(ValueError, match="format"):
        _wire.mesh_part(b"\x00\x01 garbage")
    with pytest.raises(TypeError, match="mesh"):
        _wire.mesh_part(42)


def test_sse_decoder_joins_data_lines_and_skips_comments():
    dec = _wire.SSEDecoder()
    lines = [": keep-alive", "", "event: progress", 'data: {"a":', "data: 1}", "id: 7", ""]
    out = [e for e in map(dec.feed, lines) if e is not None]
    assert out == [("progress", '{"a":\n1}', "7")]
    assert _wire.decode_data(out[0][1]) == {"a": 1}


# -- errors ----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("status", "cls", "base"),
    [
        (404, gc.NotFoundError, gc.ClientError),
        (413, gc.PayloadTooLargeError, gc.ClientError),
        (415, gc.UnsupportedMediaError, gc.ClientError),
        (422, gc.InvalidInputError, gc.ClientError),
        (409, gc.ClientError, gc.ProblemError),
        (500, gc.ServerError, gc.ProblemError),
    ],
)
def test_problem_details_become_one_exception_tree(status, cls, base):
    with client(lambda r: problem(status, "noise.frequency: bad", "noise.frequency")) as gt:
        with pytest.raises(cls) as info:
            gt.info()
    err = info.value
    assert type(err) is cls and isinstance(err, base) and isinstance(err, gc.GabortexError)
    assert (err.status, err.title, err.detail, err.field) == (
        status,
        f"T{status}",
        "noise.frequency: bad",
        "noise.frequency",
    )
    assert err.response.status_code == status


def test_a_bare_error_body_still_raises_with_the_status():
    with client(lambda r: httpx.Response(502, text="bad gateway")) as gt:
        with pytest.raises(gc.ServerError) as info:
            gt.health()
    assert info.value.status == 502 and info.value.detail == "bad gateway"
    assert info.value.field is None


# -- retries ---------------------------------------------------------------------------------


def test_429_is_retried_after_retry_after_then_succeeds():
    calls = []

    def handler(request):
        calls.append(request)
        if len(calls) < 3:
            return problem(429, "queue full", headers={"retry-after": "2"})
        return httpx.Response(200, json={"status": "ok"})

    with client(handler) as gt:
        assert gt.health() == {"status": "ok"}
    assert len(calls) == 3 and gt.slept == [2.0, 2.0]


def test_retries_are_bounded_and_the_last_answer_is_raised():
    calls = []

    def handler(request):
        calls.append(1)
        return problem(503, "loading", headers={"retry-after": "100"})

    with client(handler, retries=gc.Retry(attempts=3, max_delay=7.0)) as gt:
        with pytest.raises(gc.UnavailableError) as info:
            gt.info()
    assert len(calls) == 3 and gt.slept == [7.0, 7.0]  # capped at max_delay
    assert info.value.status == 503


def test_backoff_grows_without_retry_after_and_reads_http_dates():
    with client(lambda r: problem(429, "full"), retries=gc.Retry(attempts=4, backoff=1.0)) as gt:
        with pytest.raises(gc.RateLimitedError):
            gt.info()
    # jittered in [base / 2, base], base = 1, 2, 4
    for k, s in enumerate(gt.slept):
        assert 2.0**k / 2 <= s <= 2.0**k
    when = email.utils.formatdate(time.time() + 30, usegmt=True)
    delay = gc.Retry().delay(0, httpx.Response(429, headers={"retry-after": when}))
    assert 25 <= delay <= 30


def test_non_retryable_errors_are_not_retried():
    calls = []

    def handler(request):
        calls.append(1)
        return problem(422, "bad", "noise.seed")

    with client(handler) as gt:
        with pytest.raises(gc.InvalidInputError):
            gt.points([[0.0, 0.0, 0.0]])
    assert len(calls) == 1 and gt.slept == []


def test_refused_connections_are_retried_then_a_transport_error():
    calls = []

    def handler(request):
        calls.append(1)
        raise httpx.ConnectError("refused", request=request)

    with client(handler, retries=3) as gt:
        with pytest.raises(gc.TransportError) as info:
            gt.health()
    assert len(calls) == 3 and info.value.status is None


def test_api_key_is_a_bearer_token():
    seen = []

    def handler(request):
        seen.append(request.headers.get("authorization"))
        return httpx.Response(200, json={})

    with client(handler, api_key="s3cret") as gt:
        gt.info()
    assert seen == ["Bearer s3cret"]


# -- jobs ------------------------------------------------------------------------------------

PNG = b"\x89PNG\r\n\x1a\nfake"


def status(job_id, state, done, total, **extra):
    return {
        "id": job_id,
        "kind": "render",
        "state": state,
        "progress": {"done": done, "total": total},
        **extra,
    }


def sse(event, data):
    return f"event: {event}\ndata: {json.dumps(data)}\n\n"


class FakeJobs:
    """A render that answers 202, streams progress events, then serves the result."""

    def __init__(self, events=True, fail=False):
        self.events = events
        self.fail = fail
        self.requests = []
        self.polls = 0

    def __call__(self, request: httpx.Request):
        self.requests.append(request)
        path = request.url.path
        if request.method == "POST" and path == "/v1/render":
            return httpx.Response(
                202, json=status("j1", "queued", 0, 4), headers={"location": "/v1/jobs/j1"}
            )
        if path == "/v1/jobs/j1/events":
            if not self.events:
                return problem(404, "no events")
            last = "failed" if self.fail else "done"
            body = "".join(sse("progress", status("j1", "running", k, 4)) for k in range(4))
            body += ": keep-alive\n\n"
            body += sse(
                "done",
                status(
                    "j1",
                    last,
                    4,
                    4,
                    error={
                        "status": 422,
                        "title": "Bad",
                        "detail": "mesh: empty",
                        "errors": [{"field": "mesh"}],
                    }
                    if self.fail
                    else None,
                ),
            )
            return httpx.Response(200, text=body, headers={"content-type": "text/event-stream"})
        if path == "/v1/jobs/j1" and request.method == "GET":
            self.polls += 1
            done = min(self.polls, 4)
            return httpx.Response(
                200, json=status("j1", "done" if done == 4 else "running", done, 4)
            )
        if path == "/v1/jobs/j1/result":
            return httpx.Response(200, content=PNG, headers={"content-type": "image/png"})
        return problem(404, f"no route {path}")


def test_a_202_is_followed_through_events_to_the_result_with_progress():
    fake = FakeJobs()
    seen = []
    with client(fake) as gt:
        png = gt.render(
            b"ply\nfake",
            {"frequency": 8},
            camera=gc.Camera(width=64, height=32),
            as_job=True,
            progress=seen.append,
        )
    assert png == PNG and png.media_type == "image/png"
    assert [j.progress for j in seen] == [0.0, 0.0, 0.25, 0.5, 0.75, 1.0]
    assert seen[-1].state == "done" and seen[-1].finished
    params = json.loads(multipart_fields(fake.requests[0])["params"])
    assert params == {
        "noise": {"frequency": 8},
        "camera": {"width": 64, "height": 32},
        "async": True,
    }
    assert [r.url.path for r in fake.requests[1:]] == ["/v1/jobs/j1/events", "/v1/jobs/j1/result"]


def test_without_events_the_job_is_polled():
    fake = FakeJobs(events=False)
    seen = []
    with client(fake, poll_interval=0.1) as gt:
        job = gt.render(b"ply\nfake", wait=False)
        assert isinstance(job, gc.Job) and job.id == "j1" and job.state == "queued"
        assert gt.wait(job, progress=seen.append) == PNG
    assert fake.polls == 4 and [j.progress for j in seen] == [0.0, 0.25, 0.5, 0.75, 1.0]
    assert gt.slept == pytest.approx([0.1, 0.15, 0.225])


def test_a_failed_job_raises_job_error_with_its_problem():
    with client(FakeJobs(fail=True)) as gt:
        with pytest.raises(gc.JobError) as info:
            gt.render(b"ply\nfake")
    err = info.value
    assert err.status == 422 and err.field == "mesh" and "mesh: empty" in err.detail
    assert err.job.state == "failed" and isinstance(err, gc.GabortexError)


def test_bake_asks_for_glb_by_accept():
    seen = []

    def handler(request):
        seen.append(request)
        return httpx.Response(200, content=b"glTF....", headers={"content-type": _wire.GLB})

    with client(handler) as gt:
        out = gt.bake(trimesh.creation.box(), resolution=64, glb=True)
    assert out.media_type == _wire.GLB
    assert seen[0].headers["accept"] == _wire.GLB and seen[0].url.path == "/v1/bake"
    assert json.loads(multipart_fields(seen[0])["params"]) == {"resolution": 64}


def test_async_client_follows_jobs_and_retries():
    fake = FakeJobs()
    calls = []

    def handler(request):
        if request.url.path == "/v1/info":
            calls.append(1)
            if len(calls) == 1:
                return problem(429, "full", headers={"retry-after": "3"})
            return httpx.Response(200, json={"version": "x"})
        return fake(request)

    async def go():
        slept = []

        async def sleep(s):
            slept.append(s)

        async with gc.AsyncClient("http://gt.test", transport=httpx.MockTransport(handler)) as gt:
            gt._sleep = sleep
            seen = []
            png = await gt.render(b"ply\nfake", progress=seen.append)
            info = await gt.info()
            job = await gt.job("j1")
        return png, seen, info, slept, job

    png, seen, info, slept, job = asyncio.run(go())
    assert png == PNG and seen[-1].progress == 1.0 and len(seen) == 6
    assert info == {"version": "x"} and slept == [3.0]
    assert job.id == "j1" and job.done == 1


# -- the command line, in process ------------------------------------------------------------


def test_cli_exit_codes_tell_usage_from_refusals_from_failures(tmp_path, capsys):
    pts = tmp_path / "p.npy"
    np.save(pts, np.zeros((5, 3)))

    def answer(status_code):
        def handler(request):
            if status_code == 200:
                return httpx.Response(200, json={"values": [0.5] * 5})
            return problem(status_code, "noise.frequency: bad", "noise.frequency")

        return client(handler, retries=1)

    out = tmp_path / "v.npy"
    assert _cli.main(["points", str(pts), "-o", str(out)], client=answer(200)) == 0
    np.testing.assert_array_equal(np.load(out), np.full(5, 0.5, np.float32))
    capsys.readouterr()
    assert _cli.main(["--json", "points", str(pts)], client=answer(422)) == 3
    err = json.loads(capsys.readouterr().out)
    assert err["exit_code"] == 3 and err["error"]["field"] == "noise.frequency"
    assert _cli.main(["points", str(pts), "--json"], client=answer(500)) == 4
    assert json.loads(capsys.readouterr().out)["error"]["status"] == 500
    assert _cli.main(["points", str(tmp_path / "missing.npy")], client=answer(200)) == 2
    assert _cli.main(["points", str(pts), "--direction", "1,0"], client=answer(200)) == 2
    assert _cli.main(["texture", "-o", str(tmp_path / "t.bmp")], client=answer(200)) == 2
    assert _cli.main(["points", str(pts), "--noise", "[1, 2]"], client=answer(200)) == 2
    assert _cli.main(["frobnicate"]) == 2


def test_cli_builds_the_documented_render_request(tmp_path, capsys):
    mesh = tmp_path / "m.obj"
    mesh.write_bytes(trimesh.creation.box().export(file_type="obj").encode())
    fake = FakeJobs()
    argv = [
        "render",
        str(mesh),
        "-o",
        str(tmp_path / "out.png"),
        "--frequency",
        "8",
        "--spectrum",
        "anisotropic",
        "--direction",
        "1,0,0",
        "--size",
        "64x48",
        "--colormap=-1:0,0,0;1:1,0.5,0",
        "--light",
        "0,1,0",
        "--async",
        "--json",
    ]
    assert _cli.main(argv, client=client(fake)) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["job"] == "j1" and out["bytes"] == len(PNG)
    assert (tmp_path / "out.png").read_bytes() == PNG
    parts = multipart_fields(fake.requests[0])
    assert json.loads(parts["params"]) == {
        "noise": {"frequency": 8.0, "spectrum": "anisotropic", "direction": [1.0, 0.0, 0.0]},
        "camera": {"width": 64, "height": 48},
        "colormap": {
            "stops": [{"x": -1.0, "color": [0.0, 0.0, 0.0]}, {"x": 1.0, "color": [1.0, 0.5, 0.0]}]
        },
        "light": {"direction": [0.0, 1.0, 0.0]},
        "format": "png",
        "async": True,
    }


def test_cli_takes_negative_values_without_equals(tmp_path, capsys):
    """`--position -5,0,1`, `--colormap '-1:...'` and `--mesh-up -z` are values, not
    unknown options (argparse alone refuses them)."""
    mesh = tmp_path / "m.ply"
    mesh.write_bytes(trimesh.creation.box().export(file_type="ply"))
    fake = FakeJobs()
    argv = [
        "render",
        str(mesh),
        "-o",
        str(tmp_path / "out.png"),
        "--position",
        "-5,0,1",
        "--look-at",
        "-0.5,-1e-3,0",
        "--colormap",
        "-1:0,0,0;1:1,0.5,0",
        "--light",
        "-1,-.5,2",
        "--mesh-up",
        "-z",
        "--offset",
        "-1,0,0",
        "--async",
    ]
    assert _cli.main(argv, client=client(fake)) == 0, capsys.readouterr().err
    params = json.loads(multipart_fields(fake.requests[0])["params"])
    assert params["camera"]["position"] == [-5.0, 0.0, 1.0]
    assert params["camera"]["look_at"] == [-0.5, -1e-3, 0.0]
    assert params["colormap"]["stops"][0] == {"x": -1.0, "color": [0.0, 0.0, 0.0]}
    assert params["light"] == {"direction": [-1.0, -0.5, 2.0]}
    assert params["noise"]["transform"] == {"offset": [-1.0, 0.0, 0.0]}
    assert params["up"] == "-z"
    # an option after an option is still an option: a missing value stays a usage error
    assert _cli.main(["render", str(mesh), "-o", "x.png", "--position", "--async"]) == 2


def test_a_job_refused_by_a_full_queue_is_submitted_again():
    """A job whose work met a full queue fails with 429: the request is sent again."""
    posts = []

    def handler(request):
        path = request.url.path
        if request.method == "POST":
            posts.append(1)
            return httpx.Response(202, json=status(f"j{len(posts)}", "queued", 0, 1))
        job_id = path.split("/")[3]
        if path.endswith("/events"):
            return problem(404, "no events")
        if path.endswith("/result"):
            return httpx.Response(200, content=PNG, headers={"content-type": "image/png"})
        if job_id == "j1":
            err = {"status": 429, "title": "Too many requests", "detail": "queue full"}
            return httpx.Response(200, json=status("j1", "failed", 0, 1, error=err))
        return httpx.Response(200, json=status(job_id, "done", 1, 1))

    with client(handler) as gt:
        assert gt.bake(b"ply\nfake") == PNG
    assert len(posts) == 2 and len(gt.slept) == 1
    with client(handler, retries=1) as gt:
        posts.clear()
        with pytest.raises(gc.JobError) as info:
            gt.bake(b"ply\nfake")
    assert info.value.status == 429 and len(posts) == 1


def test_cli_noise_options_override_the_noise_json(tmp_path):
    spec = tmp_path / "noise.json"
    spec.write_text(json.dumps({"frequency": 2.0, "seed": 5, "octaves": 3}))
    args = _cli.build_parser().parse_args(
        [
            "texture",
            "-o",
            "t.png",
            "--noise",
            f"@{spec}",
            "--frequency",
            "3",
            "--period",
            "2",
            "--scale",
            "2,2,1",
            "--no-filter",
        ]
    )
    assert _cli.noise_from(args) == {
        "frequency": 3.0,
        "seed": 5,
        "octaves": 3,
        "period": 2.0,
        "filter": False,
        "transform": {"scale": [2.0, 2.0, 1.0]},
    }


def test_bump_and_normal_map_options_reach_the_request(tmp_path, capsys):
    seen = []

    def handler(request):
        seen.append(request)
        return httpx.Response(200, content=PNG, headers={"content-type": "image/png"})

    with client(handler) as gt:
        gt.render(b"ply\nfake", bump=0.05)
        gt.bake(trimesh.creation.box(), normal_map=0.02, map="normal")
        gt.bake(trimesh.creation.box(), normal_map={"strength": -0.5}, glb=True)
    params = [json.loads(multipart_fields(r)["params"]) for r in seen]
    assert params[0] == {"bump": 0.05}
    assert params[1] == {"normal_map": {"strength": 0.02}, "map": "normal"}
    assert params[2] == {"normal_map": {"strength": -0.5}}
    mesh = tmp_path / "m.obj"
    mesh.write_bytes(trimesh.creation.box().export(file_type="obj").encode())
    argv = ["bake", str(mesh), "-o", str(tmp_path / "n.png"), "--normal-map", "0.03"]
    assert _cli.main([*argv, "--map", "normal"], client=client(handler)) == 0
    argv = ["render", str(mesh), "-o", str(tmp_path / "r.png"), "--bump", "-0.1"]
    assert _cli.main(argv, client=client(handler)) == 0
    bake_params = json.loads(multipart_fields(seen[3])["params"])
    assert bake_params == {"format": "png", "normal_map": {"strength": 0.03}, "map": "normal"}
    assert json.loads(multipart_fields(seen[4])["params"]) == {"format": "png", "bump": -0.1}
    capsys.readouterr()

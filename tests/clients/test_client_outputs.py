"""`output` and `strength` in the client and the command line: what travels (a mock
transport), and the arrays and images against the raw HTTP answers and the core (a real
server)."""

from __future__ import annotations

import json

import gabortex_client as gc
import httpx
import numpy as np
import pytest
import trimesh
from client_helpers import read_image, texture_values
from gabortex_client import _cli, _wire
from test_client_mock import client, multipart_fields, npy_response

from warp_kernels import GaborNoise

NOISE = {"frequency": 5.0, "impulses": 8.0, "seed": 11}
NOISE_ARGS = ["--frequency", "5", "--impulses", "8", "--seed", "11"]


@pytest.fixture(scope="module")
def gt(server_url):
    with gc.Client(server_url, timeout=120) as c:
        yield c


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    d = tmp_path_factory.mktemp("outputs")
    trimesh.creation.icosphere(2, radius=1.0).export(d / "sphere.obj")
    trimesh.creation.icosphere(1).export(d / "small.ply")
    np.save(d / "pts.npy", np.random.default_rng(4).uniform(-1, 1, (300, 3)))
    return d


def run(url, *argv, capsys):
    code = _cli.main(["--url", url, *argv])
    out = capsys.readouterr()
    return code, out.out, out.err


# -- what travels ----------------------------------------------------------------------


def test_outputs_travel_in_every_request_shape():
    """`output` rides in the JSON body, the raw (plain or structured) .npy body's query and
    the multipart params; (N, k) answers come back as (N, k) float32 arrays whichever way;
    `vertices` keeps `format` for its answer (its older output="ply" still works, warned)."""
    seen = []

    def handler(request):
        seen.append(request)
        ctype = request.headers["content-type"]
        if request.url.path == "/v1/texture":
            return httpx.Response(200, content=b"PNG", headers={"content-type": "image/png"})
        if request.url.path == "/v1/noise/mesh":
            if request.headers["accept"] == _wire.NPY:
                return npy_response(np.ones((4, 3), np.float32))
            return httpx.Response(200, content=b"glTF", headers={"content-type": _wire.GLB})
        if ctype.startswith("application/json"):
            n = len(json.loads(request.content)["points"])
            return httpx.Response(200, json={"values": [[1.0, 2.0, 3.0]] * n})
        return npy_response(np.arange(300, dtype=np.float32).reshape(150, 2))

    with client(handler, npy_threshold=100) as gt:
        g = gt.points(np.zeros((5, 3)), output="gradient")
        assert g.shape == (5, 3) and g.dtype == np.float32
        assert json.loads(seen[-1].content)["output"] == "gradient"
        g = gt.points(np.zeros((150, 2)), mode="planar", output="gradient")
        assert g.shape == (150, 2) and g.dtype == np.float32
        assert json.loads(seen[-1].url.params["params"])["output"] == "gradient"
        gt.points(np.zeros((150, 3)), normals=np.ones((150, 3)), mode="surface", output="phase")
        # points with normals travel as one structured .npy, params in the query
        assert seen[-1].headers["content-type"] == _wire.NPY
        assert json.loads(seen[-1].url.params["params"])["output"] == "phase"
        gt.points(np.zeros((5, 3)))
        assert "output" not in json.loads(seen[-1].content)  # the service's default

        ply = b"ply\nformat ascii 1.0\nelement vertex 0\nend_header\n"
        assert gt.vertices(ply, output="gradient").shape == (4, 3)
        assert json.loads(multipart_fields(seen[-1])["params"])["output"] == "gradient"
        glb = gt.vertices(ply, output="phase", format="glb")
        assert glb.media_type == _wire.GLB and seen[-1].headers["accept"] == _wire.GLB
        assert json.loads(multipart_fields(seen[-1])["params"])["output"] == "phase"
        with pytest.warns(DeprecationWarning, match="format="):
            gt.vertices(ply, output="glb")
        assert seen[-1].headers["accept"] == _wire.GLB
        assert "output" not in json.loads(multipart_fields(seen[-1])["params"])
        with pytest.raises(ValueError, match="format"), pytest.warns(DeprecationWarning):
            gt.vertices(ply, output="ply", format="glb")
        with pytest.raises(ValueError, match="format"):
            gt.vertices(ply, format="obj")

        gt.texture(output="normal", strength=0.25, format="png")
        body = json.loads(seen[-1].content)
        assert body["output"] == "normal" and body["strength"] == 0.25


def test_client_outputs_are_the_service_schemas():
    from typing import get_args

    from service import schemas
    from warp_kernels.noise import OUTPUTS

    assert get_args(gc.Output) == OUTPUTS
    assert _cli.OUTPUTS == OUTPUTS
    assert schemas.TEXTURE_OUTPUTS == (*OUTPUTS, "normal")


def test_cli_sends_noise_output_and_strength(tmp_path, capsys):
    pts = tmp_path / "p.npy"
    np.save(pts, np.zeros((4, 3)))
    seen = []

    def handler(request):
        seen.append(request)
        if request.url.path == "/v1/texture":
            return httpx.Response(200, content=b"PNG", headers={"content-type": "image/png"})
        return httpx.Response(200, json={"values": [[0.5, 0.25, 1.0]] * 4})

    out = tmp_path / "g.npy"
    argv = ["points", str(pts), "-o", str(out), "--noise-output", "gradient"]
    assert _cli.main(argv, client=client(handler)) == 0
    assert json.loads(seen[-1].content)["output"] == "gradient"
    np.testing.assert_array_equal(np.load(out), np.tile(np.float32([0.5, 0.25, 1.0]), (4, 1)))
    txt = tmp_path / "g.csv"
    argv = ["points", str(pts), "-o", str(txt), "--noise-output", "gradient"]
    assert _cli.main(argv, client=client(handler)) == 0
    assert np.loadtxt(txt, delimiter=",").shape == (4, 3)
    argv = ["texture", "-o", str(tmp_path / "n.png"), "--noise-output", "normal"]
    assert _cli.main([*argv, "--strength", "0.5"], client=client(handler)) == 0
    body = json.loads(seen[-1].content)
    assert body["output"] == "normal" and body["strength"] == 0.5
    capsys.readouterr()
    argv = ["points", str(pts), "--noise-output", "normal"]  # not an output of points
    assert _cli.main(argv, client=client(handler)) == 2


# -- against a real server ----------------------------------------------------------


def normal_map(gradient: np.ndarray, strength: float) -> np.ndarray:
    """0.5 + n / 2, n = normalize(-s gx, -s gy, 1), y up the image (the texture's v down)."""
    n = np.stack(
        [-strength * gradient[..., 0], strength * gradient[..., 1], np.ones(gradient.shape[:2])],
        axis=-1,
    )
    return 0.5 + 0.5 * n / np.linalg.norm(n, axis=-1, keepdims=True)


@pytest.mark.parametrize("output", ["gradient", "phase", "intensity"])
def test_outputs_are_the_http_answers_and_the_cores(gt, server_url, output):
    """The library's arrays for an output equal the raw HTTP answer and the core, over
    JSON and .npy, in the core's shape ((N, 3) for the solid gradient)."""
    g = GaborNoise(**NOISE)
    p = np.random.default_rng(5).uniform(-1, 1, (1200, 3))
    want = g.evaluate(p, device="cpu", output=output)
    body = {"noise": NOISE, "points": p[:30].tolist(), "output": output}
    http = np.float32(httpx.post(f"{server_url}/v1/noise/points", json=body).json()["values"])
    small = gt.points(p[:30], NOISE, output=output)  # JSON
    assert small.shape == want[:30].shape == http.shape
    np.testing.assert_array_equal(small, http)
    np.testing.assert_array_equal(small, want[:30])
    np.testing.assert_array_equal(gt.points(p, NOISE, output=output), want)  # .npy
    q = p[:40, :2]
    np.testing.assert_array_equal(
        gt.points(q, NOISE, mode="planar", output=output),
        g.evaluate(q, mode="planar", device="cpu", output=output),
    )


def test_vertex_outputs_and_normal_map_textures(gt, server_url, work):
    sphere = work / "sphere.obj"
    mesh = trimesh.load(sphere, process=False)
    g = GaborNoise(**NOISE)
    want = g.evaluate(np.asarray(mesh.vertices), device="cpu", output="gradient")
    got = gt.vertices(sphere, NOISE, mode="solid", output="gradient")
    assert got.shape == (len(mesh.vertices), 3)
    np.testing.assert_array_equal(got, want)

    png = gt.texture(NOISE, width=24, height=16, output="normal", strength=0.05)
    body = {"noise": NOISE, "width": 24, "height": 16, "output": "normal", "strength": 0.05}
    assert png == httpx.post(f"{server_url}/v1/texture", json=body).content
    rgb = read_image(png, ".png")
    decoded = np.stack([rgb["R"], rgb["G"], rgb["B"]], axis=-1) / 255.0
    expected = normal_map(texture_values(g, 24, 16, output="gradient"), 0.05)
    assert np.abs(decoded - expected).max() <= 0.5 / 255 + 1e-6
    exr = gt.texture(NOISE, width=24, height=16, output="gradient", format="exr")
    channels = read_image(exr, ".exr")
    np.testing.assert_array_equal(
        np.stack([channels["gradient.u"], channels["gradient.v"]], axis=-1),
        texture_values(g, 24, 16, output="gradient"),
    )
    with pytest.raises(gc.InvalidInputError) as err:
        gt.texture(NOISE, width=4, height=4, strength=2.0)
    assert err.value.field == "strength"
    with pytest.raises(gc.InvalidInputError) as err:
        gt.points(np.zeros((2, 3)), {"type": "perlin"}, output="phase")
    assert err.value.field == "output"


def test_noise_outputs_from_the_command_line(server_url, work, capsys):
    """--noise-output: the files hold the same arrays as the library and the core."""
    g = GaborNoise(**NOISE)
    pts = np.load(work / "pts.npy")
    code, _, _ = run(
        server_url,
        "points",
        str(work / "pts.npy"),
        "-o",
        str(work / "grad.npy"),
        "--noise-output",
        "gradient",
        *NOISE_ARGS,
        capsys=capsys,
    )
    assert code == 0
    got = np.load(work / "grad.npy")
    assert got.shape == (300, 3)
    np.testing.assert_array_equal(got, g.evaluate(pts, device="cpu", output="gradient"))
    with gc.Client(server_url) as gt:
        np.testing.assert_array_equal(got, gt.points(pts, NOISE, output="gradient"))

    code, _, _ = run(
        server_url,
        "vertices",
        str(work / "small.ply"),
        "-o",
        str(work / "phase.ply"),
        "--mode",
        "solid",
        "--noise-output",
        "phase",
        *NOISE_ARGS,
        capsys=capsys,
    )
    assert code == 0
    raw = trimesh.load(work / "phase.ply", process=False).metadata["_ply_raw"]["vertex"]["data"]
    verts = np.asarray(trimesh.load(work / "small.ply", process=False).vertices)
    np.testing.assert_array_equal(raw["phase"], g.evaluate(verts, device="cpu", output="phase"))

    argv = ["texture", "-o", str(work / "n.png"), "--size", "20x12", "--noise-output", "normal"]
    code, _, _ = run(server_url, *argv, "--strength", "0.05", *NOISE_ARGS, capsys=capsys)
    assert code == 0
    with gc.Client(server_url) as gt:
        want = gt.texture(NOISE, width=20, height=12, output="normal", strength=0.05)
    assert (work / "n.png").read_bytes() == want
    rgb = read_image(want, ".png")
    grad = texture_values(g, 20, 12, output="gradient")
    n = np.stack([-0.05 * grad[..., 0], 0.05 * grad[..., 1], np.ones((12, 20))], axis=-1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    assert np.abs(rgb["G"] / 255.0 - (0.5 + 0.5 * n[..., 1])).max() <= 0.5 / 255 + 1e-6

    code, out, _ = run(
        server_url,
        "--json",
        "texture",
        "-o",
        str(work / "bad.png"),
        "--strength",
        "2",
        capsys=capsys,
    )
    assert code == 3 and json.loads(out)["error"]["field"] == "strength"

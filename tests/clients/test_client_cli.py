"""The `gabortex` command line against a real server: files written, JSON, progress bars,
exit codes. A few runs go through the installed console script (a subprocess); the rest
call `main(argv)` in process, which is the same code without the interpreter start-up.
"""

from __future__ import annotations

import json
import os
import pathlib
import socket
import subprocess
import sys

import numpy as np
import pytest
import trimesh
from client_helpers import edge_footprints, grey, load_mesh, png_size, read_image, texture_values
from gabortex_client import _cli

from warp_kernels import GaborNoise

NOISE_ARGS = ["--frequency", "5", "--impulses", "8", "--seed", "11"]
NOISE = {"frequency": 5.0, "impulses": 8.0, "seed": 11}


def gabortex(*args, url: str, cwd) -> subprocess.CompletedProcess:
    """The console script, with the server's URL from GABORTEX_URL."""
    script = pathlib.Path(sys.executable).with_name("gabortex")
    cmd = [str(script)] if script.exists() else [sys.executable, "-m", "gabortex_client"]
    env = {**os.environ, "GABORTEX_URL": url}
    return subprocess.run(
        [*cmd, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=120
    )


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    trimesh.creation.icosphere(2).export(d / "sphere.obj")
    trimesh.creation.icosphere(1).export(d / "small.ply")
    np.save(d / "pts.npy", np.random.default_rng(4).uniform(-1, 1, (300, 3)))
    return d


def run(url, *argv, capsys):
    code = _cli.main(["--url", url, *argv])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_render_through_the_console_script_with_a_progress_bar(server_url, work):
    r = gabortex(
        "render",
        "sphere.obj",
        "-o",
        "out.png",
        *NOISE_ARGS,
        "--spectrum",
        "anisotropic",
        "--direction",
        "1,0,0",
        "--size",
        "80x64",
        url=server_url,
        cwd=work,
    )
    assert r.returncode == 0, r.stderr
    assert png_size((work / "out.png").read_bytes()) == (80, 64)
    # stderr is not a terminal: a line per step of >= 10 % seen, the last one done at 100 %
    # (how many steps are seen depends on how fast the tiles go)
    lines = [ln.split() for ln in r.stderr.splitlines() if ln.startswith("render ")]
    assert lines and lines[-1][2:4] == ["done", "100%"]
    pcts = [int(ln[3].rstrip("%")) for ln in lines]
    assert pcts == sorted(pcts) and lines[-1][4] == "{0}/{0}".format(lines[-1][4].split("/")[0])
    assert "output=out.png" in r.stdout


def test_points_through_the_console_script_writes_the_core_values(server_url, work):
    r = gabortex(
        "--json", "points", "pts.npy", "-o", "values.npy", *NOISE_ARGS, url=server_url, cwd=work
    )
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["output"] == "values.npy" and out["count"] == 300
    want = GaborNoise(**NOISE).evaluate(np.load(work / "pts.npy"), device="cpu")
    np.testing.assert_array_equal(np.load(work / "values.npy"), want)


def test_exit_codes_of_the_console_script(server_url, work):
    r = gabortex("texture", "-o", "t.png", "--frequency", "-1", url=server_url, cwd=work)
    assert r.returncode == 3 and "noise.frequency" in r.stderr
    assert not (work / "t.png").exists()
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        dead = f"http://127.0.0.1:{s.getsockname()[1]}"
    r = gabortex("--json", "info", "--retries", "1", url=dead, cwd=work)
    assert r.returncode == 4 and json.loads(r.stdout)["error"]["status"] is None
    r = gabortex("render", url=server_url, cwd=work)  # the mesh and -o are missing
    assert r.returncode == 2 and "usage:" in r.stderr


def test_vertices_texture_and_spectrum_files(server_url, work, capsys):
    code, out, _ = run(
        server_url,
        "vertices",
        str(work / "small.ply"),
        "-o",
        str(work / "colored.ply"),
        "--footprint",
        "edges",
        *NOISE_ARGS,
        "--json",
        capsys=capsys,
    )
    assert code == 0 and json.loads(out)["media_type"] == "application/x-ply"
    mesh = load_mesh(work / "small.ply")
    colored = trimesh.load(work / "colored.ply", process=False)
    np.testing.assert_allclose(colored.vertices, mesh.vertices, atol=1e-6)
    normals, footprint = edge_footprints(mesh)
    want = GaborNoise(**NOISE).evaluate(
        np.asarray(mesh.vertices),
        normals=normals,
        footprint=footprint,
        mode="surface",
        device="cpu",
    )
    raw = colored.metadata["_ply_raw"]["vertex"]["data"]
    np.testing.assert_allclose(raw["noise"], want, atol=2e-5)
    code, _, _ = run(
        server_url,
        "vertices",
        str(work / "small.ply"),
        "-o",
        str(work / "v.npy"),
        "--mode",
        "solid",
        *NOISE_ARGS,
        capsys=capsys,
    )
    verts = np.asarray(trimesh.load(work / "small.ply", process=False).vertices)
    np.testing.assert_array_equal(
        np.load(work / "v.npy"), GaborNoise(**NOISE).evaluate(verts, device="cpu")
    )
    code, _, _ = run(
        server_url,
        "texture",
        "-o",
        str(work / "t.png"),
        "--size",
        "32x16",
        "--tileable",
        *NOISE_ARGS,
        capsys=capsys,
    )
    assert code == 0 and png_size((work / "t.png").read_bytes()) == (32, 16)
    tiled = texture_values(GaborNoise(**NOISE, period=[1.0, 1.0]), 32, 16)
    sigma = np.sqrt(GaborNoise(**NOISE).variance("planar"))
    got = read_image((work / "t.png").read_bytes(), ".png")["Y"]
    np.testing.assert_array_equal(got, grey(tiled, sigma, 255))
    code, out, _ = run(
        server_url,
        "--json",
        "spectrum",
        *NOISE_ARGS,
        "--size",
        "9",
        "-o",
        str(work / "s.npy"),
        capsys=capsys,
    )
    assert code == 0 and np.load(work / "s.npy").shape == (9, 9)
    assert json.loads(out)["variance"] == pytest.approx(GaborNoise(**NOISE).variance("planar"))
    code, _, _ = run(
        server_url, "spectrum", "--size", "9", "-o", str(work / "s.png"), capsys=capsys
    )
    assert code == 0 and png_size((work / "s.png").read_bytes()) == (9, 9)


def test_bake_png_and_glb_files(server_url, work, capsys):
    """The PNG holds the grey map of the core's bake, the GLB the same in its base colour."""
    from warp_kernels import bake

    code, _, _ = run(
        server_url,
        "bake",
        str(work / "sphere.obj"),
        "-o",
        str(work / "b.png"),
        "--resolution",
        "32",
        *NOISE_ARGS,
        capsys=capsys,
    )
    assert code == 0
    mesh = load_mesh(work / "sphere.obj")
    noise = GaborNoise(**NOISE)
    want = bake.bake(mesh.vertices, mesh.faces, noise, 32, device="cpu").texture
    expected = grey(want, np.sqrt(noise.variance("solid")), 255)
    got = read_image((work / "b.png").read_bytes(), ".png")["Y"]
    np.testing.assert_array_equal(got, expected)
    assert got.std() > 4  # not a flat grey
    code, out, err = run(
        server_url,
        "--json",
        "bake",
        str(work / "sphere.obj"),
        "-o",
        str(work / "b.glb"),
        "--resolution",
        "32",
        "--async",
        *NOISE_ARGS,
        capsys=capsys,
    )
    assert code == 0 and json.loads(out)["media_type"] == "model/gltf-binary"
    assert "bake" in err  # a job: a bar
    scene = trimesh.load(work / "b.glb")
    image = np.asarray(list(scene.geometry.values())[0].visual.material.baseColorTexture)
    np.testing.assert_array_equal(image[:, :, 0], expected)


def test_jobs_from_the_command_line(server_url, work, capsys):
    code, out, _ = run(
        server_url,
        "--json",
        "render",
        str(work / "sphere.obj"),
        "-o",
        str(work / "j.png"),
        "--size",
        "48x32",
        "--async",
        "--no-wait",
        capsys=capsys,
    )
    job = json.loads(out)["job"]
    assert code == 0 and not (work / "j.png").exists()
    code, out, _ = run(
        server_url, "--json", "job", "wait", job, "-o", str(work / "j.png"), capsys=capsys
    )
    assert code == 0 and png_size((work / "j.png").read_bytes()) == (48, 32)
    code, out, err = run(server_url, "job", "show", job, capsys=capsys)  # fetched: gone
    assert code == 3 and "404" in err


def test_a_queued_job_is_cancelled_from_the_command_line(held_server, work, capsys):
    """The job lane's only thread is held, so the job waits for its turn until cancelled."""
    with held_server.hold(1, lane=True):
        code, out, _ = run(
            held_server.url,
            "--json",
            "render",
            str(work / "sphere.obj"),
            "-o",
            str(work / "k.png"),
            "--size",
            "256x256",
            "--async",
            "--no-wait",
            capsys=capsys,
        )
        assert code == 0
        job = json.loads(out)["job"]
        code, out, _ = run(held_server.url, "--json", "job", "cancel", job, capsys=capsys)
        assert code == 0 and json.loads(out)["state"] == "cancelled"
    code, _, err = run(held_server.url, "job", "show", job, capsys=capsys)
    assert code == 3 and "404" in err and not (work / "k.png").exists()


def test_info_and_health(server_url, capsys):
    code, out, _ = run(server_url, "--json", "info", capsys=capsys)
    assert code == 0 and json.loads(out)["devices"] == ["cpu"]
    code, out, _ = run(server_url, "health", "--json", capsys=capsys)
    assert code == 0 and json.loads(out) == {"status": "ok", "ready": True}


def test_the_examples_run_against_the_server(server_url, work, tmp_path):
    examples = pathlib.Path(__file__).resolve().parents[2] / "clients" / "examples"
    env = {**os.environ, "GABORTEX_URL": server_url}
    r = subprocess.run(
        [
            sys.executable,
            str(examples / "vertex_values.py"),
            "small.ply",
            "vv.npy",
            "--frequency",
            "5",
            "--points",
        ],
        cwd=work,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    verts = np.asarray(trimesh.load(work / "small.ply", process=False).vertices)
    want = GaborNoise(frequency=5.0, spectrum="isotropic", seed=7).evaluate(verts, device="cpu")
    np.testing.assert_array_equal(np.load(work / "vv.npy"), want)
    src = tmp_path / "meshes"
    src.mkdir()
    trimesh.creation.box().export(src / "box.obj")
    trimesh.creation.icosphere(1).export(src / "ball.ply")
    (src / "broken.obj").write_text("not a mesh\n")
    r = subprocess.run(
        [
            sys.executable,
            str(examples / "batch_bake.py"),
            str(src),
            str(tmp_path / "out"),
            "--resolution",
            "32",
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 1 and "broken.obj: 422" in r.stdout  # one mesh failed
    for name in ("box", "ball"):
        assert png_size((tmp_path / "out" / f"{name}.png").read_bytes()) == (32, 32)


def test_mip_chains_from_the_command_line(server_url, work, capsys):
    """--mipmaps: an .exr is one MIP-mapped file; PNG levels are unpacked into the folder
    named by -o (texture.mip<L>.png and texture.json), each level the plain texture of its
    size; a bake's chain likewise."""
    import OpenImageIO as oiio

    exr = str(work / "chain.exr")
    code, out, _ = run(server_url, "texture", "-o", exr, "--size", "8x4", "--mipmaps",
                       *NOISE_ARGS, capsys=capsys)  # fmt: skip
    assert code == 0, out
    inp = oiio.ImageInput.open(exr)
    sizes = []
    while inp.seek_subimage(0, len(sizes)):
        sizes.append((inp.spec().width, inp.spec().height))
    inp.close()
    assert sizes == [(8, 4), (4, 2), (2, 1), (1, 1)]

    png = work / "levels" / "tile.png"
    png.parent.mkdir()
    code, out, _ = run(server_url, "--json", "texture", "-o", str(png), "--size", "8x4",
                       "--mipmaps",
                       *NOISE_ARGS, capsys=capsys)  # fmt: skip
    assert code == 0, out
    folder = work / "levels" / "tile"
    assert json.loads(out)["output"] == str(folder)
    names = sorted(p.name for p in folder.iterdir())
    assert names == ["texture.json", *(f"texture.mip{i}.png" for i in range(4))]
    assert png_size((folder / "texture.mip1.png").read_bytes()) == (4, 2)
    code, out, _ = run(server_url, "texture", "-o", str(work / "l1.png"), "--size", "4x2",
                       *NOISE_ARGS, capsys=capsys)  # fmt: skip
    assert (folder / "texture.mip1.png").read_bytes() == (work / "l1.png").read_bytes()

    tif = str(work / "bake.tif")
    code, out, _ = run(server_url, "bake", str(work / "small.ply"), "-o", tif, "--resolution",
                       "16", "--mipmaps", *NOISE_ARGS, capsys=capsys)  # fmt: skip
    assert code == 0, out
    inp = oiio.ImageInput.open(tif)
    levels = 0
    while inp.seek_subimage(0, levels):
        levels += 1
    inp.close()
    assert levels == 5


def test_a_zip_answer_with_a_path_in_a_name_is_not_unpacked(tmp_path):
    import io
    import zipfile

    from gabortex_client import Content

    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("ok.png", b"x")
        z.writestr("../evil.png", b"y")
    with pytest.raises(ValueError, match="evil"):
        Content(buf.getvalue(), "application/zip").unpack(tmp_path / "out")
    assert not (tmp_path / "evil.png").exists()


def test_udim_bake_from_the_command_line(server_url, work, capsys):
    """--udim: the tiles unpacked into the folder named by -o, one image a tile."""
    from udim_meshes import quads_obj

    (work / "tiles.obj").write_bytes(quads_obj())
    out_png = work / "udim" / "rock.png"
    out_png.parent.mkdir()
    code, out, _ = run(server_url, "--json", "bake", str(work / "tiles.obj"), "-o", str(out_png),
                       "--resolution", "8", "--udim", *NOISE_ARGS, capsys=capsys)  # fmt: skip
    assert code == 0, out
    folder = work / "udim" / "rock"
    assert json.loads(out)["output"] == str(folder)
    names = sorted(p.name for p in folder.iterdir())
    assert names == ["bake.1001.png", "bake.1002.png", "bake.1011.png", "bake.json"]
    assert png_size((folder / "bake.1002.png").read_bytes()) == (8, 8)


def test_animations_from_the_command_line(server_url, work, capsys):
    """--frames: the frames unpacked into the folder named by -o (each the still texture of
    its time), one flipbook image with --flipbook, a looping preview for -o NAME.webp."""
    from PIL import Image

    moving = [*NOISE_ARGS, "--speed", "2", "--loop", "1.5"]
    code, out, _ = run(server_url, "--json", "texture", "-o", str(work / "boil.png"),
                       "--size", "8x4", "--frames", "3", *moving, capsys=capsys)  # fmt: skip
    assert code == 0, out
    folder = work / "boil"
    names = sorted(p.name for p in folder.iterdir())
    assert names == [*(f"texture.f{f:04d}.png" for f in range(3)), "texture.json"]
    code, out, _ = run(server_url, "texture", "-o", str(work / "f1.png"), "--size", "8x4",
                       "--time", "0.5", *moving, capsys=capsys)  # fmt: skip
    assert (folder / "texture.f0001.png").read_bytes() == (work / "f1.png").read_bytes()
    code, out, _ = run(server_url, "texture", "-o", str(work / "book.png"), "--size", "8x4",
                       "--frames", "3", "--flipbook", *moving, capsys=capsys)  # fmt: skip
    assert code == 0 and png_size((work / "book.png").read_bytes()) == (16, 8)
    code, out, _ = run(server_url, "texture", "-o", str(work / "boil.webp"), "--size", "8x4",
                       "--frames", "3", *moving, capsys=capsys)  # fmt: skip
    assert code == 0, out
    assert Image.open(work / "boil.webp").n_frames == 3
    code, out, err = run(server_url, "texture", "-o", str(work / "still.webp"), *moving,
                         capsys=capsys)  # fmt: skip
    assert code == 2 and "--frames" in out + err


def test_stored_meshes_from_the_command_line(server_url, work, capsys):
    code, out, err = run(
        server_url, "--json", "mesh", "store", str(work / "sphere.obj"), capsys=capsys
    )
    assert code == 0, err
    stored = json.loads(out)
    assert stored["format"] == "obj" and stored["faces"] == 320
    code, out, _ = run(server_url, "--json", "mesh", "list", capsys=capsys)
    assert stored["id"] in [m["id"] for m in json.loads(out)["meshes"]]
    by_id, by_file = work / "by_id.png", work / "by_file.png"
    args = ["--size", "40x30", *NOISE_ARGS]
    code, _, err = run(
        server_url, "render", f"stored:{stored['id']}", "-o", str(by_id), *args, capsys=capsys
    )
    assert code == 0, err
    code, _, err = run(
        server_url, "render", str(work / "sphere.obj"), "-o", str(by_file), *args, capsys=capsys
    )
    assert code == 0, err
    assert by_id.read_bytes() == by_file.read_bytes()
    code, out, _ = run(
        server_url, "--json", "mesh", "delete", f"stored:{stored['id']}", capsys=capsys
    )
    assert code == 0 and json.loads(out) == {"mesh": stored["id"], "deleted": True}
    code, _, err = run(
        server_url, "render", f"stored:{stored['id']}", "-o", str(by_id), capsys=capsys
    )
    assert code != 0 and "no stored mesh" in err
    code, _, err = run(server_url, "mesh", "show", capsys=capsys)
    assert code == 2 and "needs the stored mesh's id" in err

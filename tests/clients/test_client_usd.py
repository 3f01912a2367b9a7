"""USD through the client library and the CLI: `accept="usdz"` on bake, `format="usdz"`
or "usda" on vertices, and `-o out.usdz` / `.usda` choosing them by extension; the
files read back with usd-core, the service's 406 for a usda bake carried as a
ProblemError."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from gabortex_client import Client, ProblemError, _cli

pxr = pytest.importorskip("pxr", reason="usd-core is not installed")
from pxr import Usd, UsdGeom, UsdShade  # noqa: E402

NOISE = {"frequency": 5.0, "impulses": 8.0, "seed": 11}
NOISE_ARGS = ["--frequency", "5", "--impulses", "8", "--seed", "11"]


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    d = tmp_path_factory.mktemp("usd")
    trimesh.creation.icosphere(1).export(d / "ball.obj")
    return d


def run(url, *argv, capsys):
    code = _cli.main(["--url", url, *argv])
    out = capsys.readouterr()
    return code, out.out, out.err


def only_mesh(path) -> tuple[object, UsdGeom.Mesh]:
    stage = Usd.Stage.Open(str(path))
    (mesh,) = [UsdGeom.Mesh(p) for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)]
    return stage, mesh


def test_library_asks_for_usd(server_url, work):
    with Client(server_url) as gt:
        values = gt.vertices(str(work / "ball.obj"), NOISE)
        usda = gt.vertices(str(work / "ball.obj"), NOISE, format="usda")
        assert usda.media_type == "model/vnd.usda"
        usdz = gt.bake(str(work / "ball.obj"), NOISE, resolution=16, accept="usdz")
        assert usdz.media_type == "model/vnd.usdz+zip"
        with pytest.raises(ProblemError) as info:
            gt.bake(str(work / "ball.obj"), NOISE, resolution=16, accept="usda")
        assert info.value.status == 406 and info.value.field == "accept"
        with pytest.raises(ValueError, match="accept"):
            gt.bake(str(work / "ball.obj"), NOISE, accept="fbx")
    usda.save(work / "v.usda")
    stage, mesh = only_mesh(work / "v.usda")
    noise = UsdGeom.PrimvarsAPI(mesh).GetPrimvar("noise").Get()
    np.testing.assert_array_equal(np.asarray(noise), values)
    usdz.save(work / "b.usdz")
    stage, mesh = only_mesh(work / "b.usdz")
    material, _ = UsdShade.MaterialBindingAPI(mesh).ComputeBoundMaterial()
    assert material and material.ComputeSurfaceSource()[0].GetIdAttr().Get() == "UsdPreviewSurface"


def test_cli_chooses_usd_by_extension(server_url, work, capsys):
    code, out, _ = run(server_url, "--json", "bake", str(work / "ball.obj"), "-o",
                       str(work / "c.usdz"), "--resolution", "16", *NOISE_ARGS,
                       capsys=capsys)  # fmt: skip
    assert code == 0 and json.loads(out)["media_type"] == "model/vnd.usdz+zip"
    _, mesh = only_mesh(work / "c.usdz")
    assert len(mesh.GetPointsAttr().Get()) == len(trimesh.load(work / "ball.obj").vertices)
    code, out, _ = run(server_url, "--json", "vertices", str(work / "ball.obj"), "-o",
                       str(work / "c.usda"), *NOISE_ARGS, capsys=capsys)  # fmt: skip
    assert code == 0
    assert (work / "c.usda").read_bytes().startswith(b"#usda 1.0")
    _, mesh = only_mesh(work / "c.usda")
    assert UsdGeom.PrimvarsAPI(mesh).GetPrimvar("noise").GetInterpolation() == "vertex"

"""Answers imported back into Blender (bpy): names, transforms and orientation survive.

Needs Blender as a Python module (`pip install bpy==4.5.*`, Python 3.11, ~370 MB); it is
not a dependency of the project, so without it these tests are skipped. The expectations
are Blender's own facts about the scenes when it exported them (manifest.json).
"""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

bpy = pytest.importorskip(
    "bpy", reason="Blender's bpy is not installed (pip install bpy==4.5.*): no re-import"
)

HERE = os.path.join(os.path.dirname(__file__), "..", "fixtures", "blender")
MANIFEST = json.load(open(os.path.join(HERE, "manifest.json")))
NOISE = {"frequency": 2.0, "impulses": 8.0, "seed": 3}


def answer(client, name, accept, route="/v1/noise/mesh", params=None):
    with open(os.path.join(HERE, name), "rb") as f:
        files = {"mesh": (name, f.read())}
    form = {"params": json.dumps(params or {"noise": NOISE})}
    r = client.post(route, files=files, data=form, headers={"accept": accept})
    assert r.status_code == 200, r.text
    return r.content


def imported(path: str, kind: str) -> dict:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    if kind == "glb":
        bpy.ops.import_scene.gltf(filepath=path)
    else:
        bpy.ops.wm.ply_import(filepath=path)
    return {o.name: o for o in bpy.context.scene.objects if o.type == "MESH"}


@pytest.mark.parametrize("accept", ["model/gltf-binary", "application/x-ply"])
def test_two_objects_come_back_where_blender_put_them(client, tmp_path, accept):
    kind = "glb" if "gltf" in accept else "ply"
    path = str(tmp_path / f"answer.{kind}")
    with open(path, "wb") as f:
        f.write(answer(client, "two_objects_shared.glb", accept))
    objs = imported(path, kind)
    want = {o["name"]: o for o in MANIFEST["scenes"]["two_objects_shared"]["objects"]}
    if kind == "glb":  # objects, names and transforms
        assert set(objs) == set(want)
        for name, o in objs.items():
            np.testing.assert_allclose(
                np.array(o.matrix_world), np.array(want[name]["matrix_world"]), atol=1e-5
            )
        return
    # PLY holds one object in world space, +z up: where Blender puts the original's vertices
    (o,) = objs.values()
    world = np.array([tuple(o.matrix_world @ v.co) for v in o.data.vertices])
    original = imported(os.path.join(HERE, "two_objects_shared.glb"), "glb")
    want_world = np.concatenate(
        [
            np.array([tuple(w.matrix_world @ v.co) for v in w.data.vertices])
            for w in original.values()
        ]
    )
    np.testing.assert_allclose(world.max(axis=0), want_world.max(axis=0), atol=1e-5)
    np.testing.assert_allclose(world.min(axis=0), want_world.min(axis=0), atol=1e-5)
    np.testing.assert_allclose(world.mean(axis=0), want_world.mean(axis=0), atol=1e-5)


def test_baked_glb_imports_with_its_texture(client, tmp_path):
    path = str(tmp_path / "baked.glb")
    with open(path, "wb") as f:
        f.write(
            answer(
                client,
                "cylinder.ply",
                "model/gltf-binary",
                "/v1/bake",
                {"noise": NOISE, "resolution": 64},
            )
        )
    objs = imported(path, "glb")
    (o,) = objs.values()
    mat = o.active_material
    assert mat is not None and any(n.type == "TEX_IMAGE" for n in mat.node_tree.nodes)
    lo = np.min([tuple(o.matrix_world @ v.co) for v in o.data.vertices], axis=0)
    hi = np.max([tuple(o.matrix_world @ v.co) for v in o.data.vertices], axis=0)
    want = MANIFEST["scenes"]["cylinder"]["objects"][0]["bbox_local"]  # Blender's, +z up
    np.testing.assert_allclose(lo, want[0], atol=1e-4)
    np.testing.assert_allclose(hi, want[1], atol=1e-4)

"""A baked normal map read by Blender (bpy) shades like the noise's own gradient.

The service bakes a GLB with its normal map; Blender imports it (its glTF importer wires
the material's normalTexture through a Normal Map node in tangent space, with tangents
Blender computes itself by MikkTSpace) and Cycles bakes the shading normal of every texel
in object space: Blender's own reading of the map. That must be the bumped normal
normalize(n - s grad_s v) of the core's gradient output at the texel centres, and the
Lambert shading max(0, n . l) of a fixed directional light the same; the GLB's TANGENT
attribute must be Blender's MikkTSpace tangent. The same comparisons run on deliberately
broken answers (the green channel flipped, the tangents' handedness flipped) and must fail.

Needs Blender as a Python module (`pip install bpy==4.5.17`, Python 3.11, ~370 MB; it
pins numpy < 2); it is not a dependency of the project, so without it these tests are
skipped.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from normal_map_helpers import (
    NOISE,
    angles,
    bumped_normals,
    flip_tangent_w,
    png_rgb,
    read_glb,
    replace_image,
    sphere_obj,
    surface_samples,
)

from warp_kernels import GaborNoise

bpy = pytest.importorskip(
    "bpy", reason="Blender's bpy is not installed (pip install bpy==4.5.17): no Blender check"
)

RES = 64
STRENGTH = 0.03
LIGHT = np.array([0.45, 0.8, 0.4]) / np.linalg.norm([0.45, 0.8, 0.4])
# Blender reads the 8-bit map with its own tangents and unnormalised interpolation:
# measured median 0.004 rad and at most 0.02 rad on this sphere; a flipped green channel
# is off by a median 0.2 rad
MEDIAN_ANGLE, MAX_ANGLE, BROKEN_MEDIAN = 0.01, 0.05, 0.1


def blender_reading(tmp_path, data: bytes, resolution: int) -> dict:
    """Blender's normals of every texel of the GLB's one object (R, R, 3) in glTF's y-up
    object space, rows from the top as in the PNG, and its MikkTSpace tangents per
    loop: (vertex index, tangent (glTF axes), bitangent sign)."""
    path = str(tmp_path / "baked.glb")
    with open(path, "wb") as f:
        f.write(data)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.import_scene.gltf(filepath=path)
    (obj,) = [o for o in bpy.context.scene.objects if o.type == "MESH"]
    nodes = obj.active_material.node_tree.nodes
    assert any(n.bl_idname == "ShaderNodeNormalMap" for n in nodes), "the map is not wired"
    image = bpy.data.images.new("shading", resolution, resolution, float_buffer=True, alpha=True)
    image.colorspace_settings.name = "Non-Color"
    target = nodes.new("ShaderNodeTexImage")
    target.image = image
    nodes.active = target  # the bake writes into the material's active image node
    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = 1
    bpy.context.view_layer.objects.active = obj
    obj.select_set(True)
    result = bpy.ops.object.bake(type="NORMAL", normal_space="OBJECT", margin=0, use_clear=True)
    assert result == {"FINISHED"}
    pixels = np.empty(resolution * resolution * 4, dtype=np.float32)
    image.pixels.foreach_get(pixels)
    rgb = pixels.reshape(resolution, resolution, 4)[::-1, :, :3].astype(np.float64)
    nb = 2.0 * rgb - 1.0
    # Blender's z-up object axes back to glTF's y-up ones: (x, y, z)_gltf = (x, z, -y)_blender
    normals = np.stack([nb[..., 0], nb[..., 2], -nb[..., 1]], axis=-1)
    mesh = obj.data
    mesh.calc_tangents()
    index = np.array([loop.vertex_index for loop in mesh.loops])
    t = np.array([loop.tangent[:] for loop in mesh.loops])
    sign = np.array([loop.bitangent_sign for loop in mesh.loops])
    co = np.array([v.co[:] for v in mesh.vertices])
    return {
        "normals": normals,
        "loop_vertex": index,
        "loop_tangent": np.stack([t[:, 0], t[:, 2], -t[:, 1]], axis=1),
        "loop_sign": sign,
        "positions": np.stack([co[:, 0], co[:, 2], -co[:, 1]], axis=1),
    }


def normal_errors(reading: dict, samples: dict, want: np.ndarray) -> np.ndarray:
    got = reading["normals"][samples["rows"], samples["cols"]]
    got = got / np.linalg.norm(got, axis=1, keepdims=True)
    return angles(got, want)


def lambert(n: np.ndarray) -> np.ndarray:
    return np.maximum(0.0, n @ LIGHT)


def tangents_agree(reading: dict, glb: dict) -> bool:
    """Blender's MikkTSpace tangent of every loop is the GLB's TANGENT of its vertex."""
    mine = glb["tangents"][reading["loop_vertex"]]
    same_direction = np.sum(mine[:, :3] * reading["loop_tangent"], axis=1) > 0.999
    return bool(np.all(same_direction) and np.all(mine[:, 3] == reading["loop_sign"]))


@pytest.mark.parametrize("mirrored", [False, True], ids=["uvs", "mirrored-uvs"])
@pytest.mark.parametrize("mode", ["solid", "surface"])
def test_blender_shades_the_baked_map_like_the_noise_gradient(
    client, device, tmp_path, mode, mirrored
):
    params = {
        "noise": NOISE,
        "mode": mode,
        "resolution": RES,
        "normal_map": {"strength": STRENGTH},
        "format": "glb",
    }
    r = client.post(
        "/v1/bake",
        files={"mesh": ("sphere.obj", sphere_obj(mirrored))},
        data={"params": json.dumps(params)},
    )
    assert r.status_code == 200, r.text
    glb = read_glb(r.content)
    samples = surface_samples(glb, RES)
    want = bumped_normals(GaborNoise(**NOISE), mode, samples, STRENGTH, device)
    assert np.median(angles(want, samples["n"])) > 0.1  # relief worth checking

    reading = blender_reading(tmp_path, r.content, RES)
    # Blender kept the GLB's vertices in order (so loops index them)
    np.testing.assert_allclose(reading["positions"], glb["positions"], atol=1e-6)
    err = normal_errors(reading, samples, want)
    assert np.median(err) < MEDIAN_ANGLE and err.max() < MAX_ANGLE, (np.median(err), err.max())
    got = reading["normals"][samples["rows"], samples["cols"]]
    got = got / np.linalg.norm(got, axis=1, keepdims=True)
    assert np.abs(lambert(got) - lambert(want)).max() < MAX_ANGLE
    assert tangents_agree(reading, glb)
    assert np.all(reading["loop_sign"] == (-1.0 if mirrored else 1.0))

    # the same comparisons fail for a flipped green channel ...
    flipped = glb["normal_image"].copy()
    flipped[:, :, 1] = 255 - flipped[:, :, 1]
    source = glb["gltf"].textures[glb["normal_info"].index].source
    broken = replace_image(r.content, source, png_rgb(flipped))
    err = normal_errors(blender_reading(tmp_path, broken, RES), samples, want)
    assert np.median(err) > BROKEN_MEDIAN, np.median(err)
    # ... and for the other handedness in the GLB's tangents
    assert not tangents_agree(reading, read_glb(flip_tangent_w(r.content)))

"""The glTF rules of `gltf_rules`, each shown to catch a file broken on purpose: a valid
textured GLB (and its Draco twin) from the service's writer passes, and each breakage of
it (header, extensions, views, accessors, data, indices, materials, images, nodes, Draco)
is reported under the rule it breaks."""

from __future__ import annotations

import copy
import struct

import numpy as np
import pytest
from gltf_rules import COMPONENT, WIDTH, join, problems, rules, split

from service import meshio
from service.meshio import writers


def _quad_scene():
    """A two-triangle square read as the service reads an upload, and the writer's parts
    for it (tangents included)."""
    scene = meshio.read_mesh(
        b"v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n"
        b"f 1/1 2/2 3/3\nf 1/1 3/3 4/4\n",
        "obj",
    )
    obj = scene.objects[0]
    normals = np.tile([0.0, 0.0, 1.0], (len(obj.positions), 1))
    tangents = np.tile([1.0, 0.0, 0.0, 1.0], (len(obj.positions), 1)).astype(np.float32)
    return scene, {0: (obj.positions, obj.triangles, obj.uvs, normals, tangents)}


def _png(shape=(4, 4, 3)) -> bytes:
    from service.answers.png import png_bytes

    return png_bytes(np.full(shape, 128, dtype=np.uint8))


def valid_glb(draco: bool = False) -> bytes:
    scene, parts = _quad_scene()
    material = writers.TexturedMaterial(
        base_color=_png(), orm=_png(), metallic_roughness_texture=True, occlusion_texture=True,
        normal=_png(), texture_transform={"offset": [0, 0], "rotation": 0.0, "scale": [4, 4]},
    )  # fmt: skip
    return writers.textured_glb_bytes(scene, parts, material=material, draco=draco)


@pytest.fixture(scope="module")
def good() -> tuple[dict, bytes]:
    return split(valid_glb())


@pytest.fixture(scope="module")
def good_draco() -> tuple[dict, bytes]:
    return split(valid_glb(draco=True))


def test_the_valid_files_pass():
    assert problems(valid_glb()) == []
    assert problems(valid_glb(draco=True)) == []


def _values(doc: dict, blob: bytearray, index: int) -> np.ndarray:
    """A writable view of an accessor's values inside `blob` (tightly packed views)."""
    acc = doc["accessors"][index]
    view = doc["bufferViews"][acc["bufferView"]]
    start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
    dtype = np.dtype(COMPONENT[acc["componentType"]])
    width = WIDTH[acc["type"]]
    arr = np.frombuffer(blob, dtype=dtype, count=acc["count"] * width, offset=start)
    return arr.reshape(acc["count"], width)


def _attr(doc: dict, name: str) -> int:
    return doc["meshes"][0]["primitives"][0]["attributes"][name]


def _prim(doc: dict) -> dict:
    return doc["meshes"][0]["primitives"][0]


def _image_view(doc: dict) -> dict:
    return doc["bufferViews"][doc["images"][0]["bufferView"]]


def _set_data(name: str, change):
    def brk(doc, blob):
        change(_values(doc, blob, _attr(doc, name)))

    return brk


def _set_index(value: int):
    def brk(doc, blob):
        _values(doc, blob, _prim(doc)["indices"])[0, 0] = value

    return brk


# (rule, breakage of (JSON document, BIN bytes) in place)
BREAKAGES = {
    "BUFFER_GLB_CHUNK_TOO_BIG": lambda d, b: d["buffers"][0].update(
        byteLength=d["buffers"][0]["byteLength"] - 8
    ),
    "UNDECLARED_EXTENSION": lambda d, b: d.update(extensionsUsed=["KHR_materials_unlit"]),
    "NOT_IN_USED_EXTENSIONS": lambda d, b: d.update(extensionsRequired=["EXT_meshopt"]),
    "ARRAY_LENGTH_OR_DUPLICATES": lambda d, b: d.update(
        extensionsUsed=["KHR_texture_transform"] * 2
    ),
    "BUFFER_VIEW_TOO_LONG": lambda d, b: d["bufferViews"][-1].update(
        byteLength=d["bufferViews"][-1]["byteLength"] + 64
    ),
    "BUFFER_VIEW_TARGET_OVERRIDE": lambda d, b: _image_view(d).update(target=34962),
    "ACCESSOR_MIN_MISMATCH": lambda d, b: d["accessors"][_attr(d, "POSITION")].update(
        min=[-0.5, 0.0, 0.0]
    ),
    "ACCESSOR_MAX_MISMATCH": lambda d, b: d["accessors"][_attr(d, "POSITION")].update(
        max=[1.0, 2.0, 0.0]
    ),
    "MESH_PRIMITIVE_POSITION_ACCESSOR_WITHOUT_BOUNDS": lambda d, b: [
        d["accessors"][_attr(d, "POSITION")].pop(k) for k in ("min", "max")
    ],
    "ACCESSOR_TOTAL_OFFSET_ALIGNMENT": lambda d, b: d["accessors"][_attr(d, "NORMAL")].update(
        byteOffset=2
    ),
    "ACCESSOR_VERTEX_ATTRIBUTE_ALIGNMENT": lambda d, b: d["bufferViews"][
        d["accessors"][_attr(d, "NORMAL")]["bufferView"]
    ].update(
        byteOffset=d["bufferViews"][d["accessors"][_attr(d, "NORMAL")]["bufferView"]]["byteOffset"]
        + 2
    ),  # fmt: skip
    "ACCESSOR_TOO_LONG": lambda d, b: d["accessors"][_attr(d, "TEXCOORD_0")].update(count=40),
    "ACCESSOR_INVALID_FLOAT": _set_data("POSITION", lambda v: v.__setitem__((0, 0), np.nan)),
    "ACCESSOR_NON_UNIT": _set_data("NORMAL", lambda v: v.__imul__(1.01)),
    "ACCESSOR_NON_UNIT ": _set_data("TANGENT", lambda v: v.__setitem__((1, 0), 0.9)),
    "ACCESSOR_INVALID_SIGN": _set_data("TANGENT", lambda v: v.__setitem__((2, 3), 0.5)),
    "ACCESSOR_INDEX_OOB": _set_index(4),
    "ACCESSOR_INDEX_PRIMITIVE_RESTART": _set_index(65535),
    "MESH_PRIMITIVE_INCOMPATIBLE_MODE": lambda d, b: d["accessors"][_prim(d)["indices"]].update(
        count=5
    ),
    "BUFFER_VIEW_TARGET_MISMATCH": lambda d, b: d["bufferViews"][
        d["accessors"][_prim(d)["indices"]]["bufferView"]
    ].update(target=34962),
    "MESH_PRIMITIVE_UNEQUAL_ACCESSOR_COUNT": lambda d, b: d["accessors"][_attr(d, "NORMAL")].update(
        count=3
    ),
    "MESH_PRIMITIVE_ATTRIBUTE_TYPE": lambda d, b: d["accessors"][_attr(d, "NORMAL")].update(
        type="VEC2"
    ),
    "MESH_PRIMITIVE_NO_TEXCOORD": lambda d, b: _prim(d)["attributes"].pop("TEXCOORD_0"),
    "MESH_PRIMITIVE_NO_TEXCOORD ": lambda d, b: d["materials"][0]["occlusionTexture"].update(
        texCoord=1
    ),
    "MESH_PRIMITIVE_NO_NORMAL": lambda d, b: _prim(d)["attributes"].pop("NORMAL"),
    "IMAGE_MIME_TYPE_INVALID": lambda d, b: d["images"][1].update(mimeType="image/jpeg"),
    "UNRESOLVED_REFERENCE": lambda d, b: d["textures"][0].update(source=9),
    "NODE_PARENT_OVERRIDE": lambda d, b: d["nodes"].extend([{"children": [0]}] * 2),
    "NODE_MATRIX_INVALID": lambda d, b: d["nodes"][0].update(matrix=[1.0] * 12),
    "UNKNOWN_ASSET_MAJOR_VERSION": lambda d, b: d["asset"].update(version="3.0"),
}


@pytest.mark.parametrize("rule", sorted(BREAKAGES))
def test_each_rule_catches_its_breakage(good, rule):
    doc, blob = copy.deepcopy(good[0]), bytearray(good[1])
    BREAKAGES[rule](doc, blob)
    assert rule.strip() in rules(join(doc, bytes(blob))), problems(join(doc, bytes(blob)))


def test_the_image_bytes_must_be_what_the_mime_type_says(good):
    doc, blob = copy.deepcopy(good[0]), bytearray(good[1])
    start = _image_view(doc)["byteOffset"]
    blob[start : start + 4] = b"\xff\xd8\xff\xe0"  # a JPEG's first bytes under image/png
    assert "IMAGE_MIME_TYPE_INVALID" in rules(join(doc, bytes(blob)))


@pytest.mark.parametrize(
    ("rule", "edit"),
    [
        ("GLB_INVALID_MAGIC", lambda g: b"glTX" + g[4:]),
        ("GLB_INVALID_VERSION", lambda g: g[:4] + struct.pack("<I", 1) + g[8:]),
        ("GLB_LENGTH_MISMATCH", lambda g: g + b"\0\0\0\0"),
        (
            "GLB_CHUNK_LENGTH_UNALIGNED",
            lambda g: g[:12] + struct.pack("<I", struct.unpack_from("<I", g, 12)[0] - 1) + g[16:],
        ),  # fmt: skip
        ("GLB_UNKNOWN_CHUNK_TYPE", lambda g: g.replace(b"BIN\0", b"XYZ\0", 1)),
    ],
)
def test_the_container_rules(rule, edit):
    assert rule in rules(edit(valid_glb()))


DRACO_BREAKAGES = {
    "KHR_DRACO_NOT_REQUIRED": lambda d: d.pop("extensionsRequired"),
    "UNDECLARED_EXTENSION": lambda d: d.update(extensionsUsed=["KHR_texture_transform"]),
    "ACCESSOR_MIN_MISMATCH": lambda d: d["accessors"][_attr(d, "POSITION")].update(
        min=[0.0, -1.0, 0.0]
    ),
    "ACCESSOR_COUNT_MISMATCH": lambda d: [
        d["accessors"][i].update(count=5) for i in _prim(d)["attributes"].values()
    ],
    "KHR_DRACO_ATTRIBUTE_MISSING": lambda d: _prim(d)["extensions"]["KHR_draco_mesh_compression"][
        "attributes"
    ].update(NORMAL=42),
    "MESH_PRIMITIVE_POSITION_ACCESSOR_WITHOUT_BOUNDS": lambda d: [
        d["accessors"][_attr(d, "POSITION")].pop(k) for k in ("min", "max")
    ],
}


@pytest.mark.parametrize("rule", sorted(DRACO_BREAKAGES))
def test_each_draco_rule_catches_its_breakage(good_draco, rule):
    doc = copy.deepcopy(good_draco[0])
    DRACO_BREAKAGES[rule](doc)
    assert rule in rules(join(doc, good_draco[1]))

"""Reading a baked GLB's normal map back, and what it should hold, for the normal-map tests.

Everything here is the tests' own arithmetic, written from the glTF specification rather
than from the service: the GLB's attributes, the texel centres of its UVs (rasterised in
numpy), the tangent-space decode a glTF viewer does, and the bumped normal
normalize(n - s grad_s v) from the core's gradient output.
"""

from __future__ import annotations

import os
import tempfile

import numpy as np
import pygltflib

from warp_kernels import analytic

HERE = os.path.join(os.path.dirname(__file__), "..", "fixtures", "blender")
NOISE = {"frequency": 3.0, "impulses": 8.0, "seed": 7}
COMPONENTS = {5126: "<f4", 5125: "<u4", 5123: "<u2", 5121: "u1"}
WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}


def sphere_obj(mirrored: bool = False) -> bytes:
    """Blender's UV sphere (smart-project UVs); mirrored: u -> 1 - u (left-handed UVs)."""
    with open(os.path.join(HERE, "sphere.obj")) as f:
        lines = f.read().splitlines()
    if mirrored:
        for k, line in enumerate(lines):
            if line.startswith("vt "):
                u, v = map(float, line.split()[1:3])
                lines[k] = f"vt {1.0 - u:.6f} {v:.6f}"
    return ("\n".join(lines) + "\n").encode()


def decode_png(data: bytes) -> np.ndarray:
    """PNG bytes -> (H, W, C) uint8 through OpenImageIO (as the service's other tests)."""
    import OpenImageIO as oiio

    fd, path = tempfile.mkstemp(suffix=".png")
    os.close(fd)
    try:
        with open(path, "wb") as f:
            f.write(data)
        buf = oiio.ImageBuf(path)
        return np.asarray(buf.get_pixels(oiio.UINT8))
    finally:
        os.remove(path)


def read_glb(data: bytes) -> dict:
    """The one textured primitive of a baked GLB: positions, normals, tangents (V, 4),
    uvs (glTF's, v down), faces, the base colour and normal images (H, W, C) uint8, the
    material's normalTexture info, and the node's matrix (identity when none)."""
    gltf = pygltflib.GLTF2.load_from_bytes(data)
    blob = gltf.binary_blob()

    def array(index):
        acc = gltf.accessors[index]
        view = gltf.bufferViews[acc.bufferView]
        start = (view.byteOffset or 0) + (acc.byteOffset or 0)
        dtype = np.dtype(COMPONENTS[acc.componentType])
        width = WIDTH[acc.type]
        flat = np.frombuffer(blob, dtype=dtype, count=acc.count * width, offset=start)
        return flat.reshape(acc.count, width) if width > 1 else flat

    def image(index):
        view = gltf.bufferViews[gltf.images[index].bufferView]
        start = view.byteOffset or 0
        return decode_png(blob[start : start + view.byteLength])

    (mesh,) = gltf.meshes
    (prim,) = mesh.primitives
    a = prim.attributes
    material = gltf.materials[prim.material]
    node = next(n for n in gltf.nodes if n.mesh is not None)
    matrix = np.eye(4) if node.matrix is None else np.array(node.matrix).reshape(4, 4).T
    normal_info = material.normalTexture
    return {
        "gltf": gltf,
        "positions": array(a.POSITION).astype(np.float64),
        "normals": array(a.NORMAL).astype(np.float64),
        "tangents": None if a.TANGENT is None else array(a.TANGENT).astype(np.float64),
        "uvs": array(a.TEXCOORD_0).astype(np.float64),
        "faces": array(prim.indices).reshape(-1, 3).astype(np.int64),
        "color": image(gltf.textures[material.pbrMetallicRoughness.baseColorTexture.index].source),
        "normal_info": normal_info,
        "normal_image": None
        if normal_info is None
        else image(gltf.textures[normal_info.index].source),
        "matrix": matrix,
    }


def read_glb_objects(data: bytes) -> tuple[list[dict], np.ndarray]:
    """Every mesh node of a baked GLB as `read_glb`'s dicts (positions, normals, tangents,
    uvs, faces, and `matrix` its world matrix through the node hierarchy), and the shared
    normal image (H, W, 3) uint8."""
    gltf = pygltflib.GLTF2.load_from_bytes(data)
    blob = gltf.binary_blob()

    def array(index):
        acc = gltf.accessors[index]
        view = gltf.bufferViews[acc.bufferView]
        start = (view.byteOffset or 0) + (acc.byteOffset or 0)
        width = WIDTH[acc.type]
        flat = np.frombuffer(
            blob, dtype=COMPONENTS[acc.componentType], count=acc.count * width, offset=start
        )
        return flat.reshape(acc.count, width) if width > 1 else flat

    world = {}

    def walk(k, parent):
        node = gltf.nodes[k]
        local = np.eye(4) if node.matrix is None else np.array(node.matrix).reshape(4, 4).T
        world[k] = parent @ local
        for child in node.children or []:
            walk(child, world[k])

    for root in gltf.scenes[gltf.scene].nodes:
        walk(root, np.eye(4))
    objects = []
    for k, node in enumerate(gltf.nodes):
        if node.mesh is None:
            continue
        (prim,) = gltf.meshes[node.mesh].primitives
        a = prim.attributes
        objects.append(
            {
                "name": node.name,
                "positions": array(a.POSITION).astype(np.float64),
                "normals": array(a.NORMAL).astype(np.float64),
                "tangents": array(a.TANGENT).astype(np.float64),
                "uvs": array(a.TEXCOORD_0).astype(np.float64),
                "faces": array(prim.indices).reshape(-1, 3).astype(np.int64),
                "matrix": world[k],
            }
        )
    texture = gltf.textures[gltf.materials[0].normalTexture.index]
    view = gltf.bufferViews[gltf.images[texture.source].bufferView]
    start = view.byteOffset or 0
    return objects, decode_png(blob[start : start + view.byteLength])


def _edge(u, v, p):
    # twice the signed area of (u, v, p) for rows p
    return (v[0] - u[0]) * (p[:, 1] - u[1]) - (v[1] - u[1]) * (p[:, 0] - u[0])


def texel_centres(uvs: np.ndarray, faces: np.ndarray, resolution: int, margin: float = 1e-3):
    """The texel centres strictly inside a UV triangle (barycentrics > margin: no ties).

    uvs : glTF's (v down: texel row j at v = (j + 1/2) / R). Returns (rows, cols, face,
    barycentrics (k, 3)).
    """
    r = resolution
    rows, cols, face, bary = [], [], [], []
    xy = uvs * r  # texel coordinates: x right, y down
    for f, (i0, i1, i2) in enumerate(faces):
        a, b, c = xy[i0], xy[i1], xy[i2]
        area = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
        if abs(area) < 1e-12:
            continue
        lo = np.floor(np.minimum(np.minimum(a, b), c) - 0.5).astype(int)
        hi = np.ceil(np.maximum(np.maximum(a, b), c) - 0.5).astype(int)
        xs, ys = np.meshgrid(
            np.arange(max(lo[0], 0), min(hi[0], r - 1) + 1),
            np.arange(max(lo[1], 0), min(hi[1], r - 1) + 1),
        )
        p = np.stack([xs.ravel() + 0.5, ys.ravel() + 0.5], axis=1)

        w = np.stack([_edge(b, c, p), _edge(c, a, p), _edge(a, b, p)], axis=1) / area
        inside = np.all(w > margin, axis=1)
        rows.append(ys.ravel()[inside])
        cols.append(xs.ravel()[inside])
        face.append(np.full(inside.sum(), f))
        bary.append(w[inside])
    return (
        np.concatenate(rows),
        np.concatenate(cols),
        np.concatenate(face),
        np.concatenate(bary),
    )


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def surface_samples(glb: dict, resolution: int) -> dict:
    """Each interior texel centre's world point P, unit normal N, footprint J (k, 3, 2) =
    0.5 [dP/du, dP/dv] / R of its triangle, and the GLB's interpolated tangent (T, w)."""
    rows, cols, face, w = texel_centres(glb["uvs"], glb["faces"], resolution)
    m = glb["matrix"]
    pos = glb["positions"] @ m[:3, :3].T + m[:3, 3]
    nrm = glb["normals"] @ np.linalg.inv(m[:3, :3])
    tri = glb["faces"][face]
    p = np.einsum("kj,kjd->kd", w, pos[tri])
    n = _unit(np.einsum("kj,kjd->kd", w, nrm[tri]))
    # [dP/du dP/dv] of each triangle, with OpenGL's v (up): v_gl = 1 - v_gltf
    uv = glb["uvs"].copy()
    uv[:, 1] = 1.0 - uv[:, 1]
    e1, e2 = pos[tri[:, 1]] - pos[tri[:, 0]], pos[tri[:, 2]] - pos[tri[:, 0]]
    d1, d2 = uv[tri[:, 1]] - uv[tri[:, 0]], uv[tri[:, 2]] - uv[tri[:, 0]]
    det = (d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1])[:, None]
    dpdu = (e1 * d2[:, 1:2] - e2 * d1[:, 1:2]) / det
    dpdv = (e2 * d1[:, 0:1] - e1 * d2[:, 0:1]) / det
    out = {"rows": rows, "cols": cols, "p": p, "n": n}
    out["footprint"] = 0.5 / resolution * np.stack([dpdu, dpdv], axis=-1)
    if glb["tangents"] is not None:
        t = np.einsum("kj,kjd->kd", w, glb["tangents"][tri])
        out["t"] = _unit(t[:, :3] @ m[:3, :3].T)
        out["w"] = np.where(t[:, 3] < 0, -1.0, 1.0)
    return out


def bumped_normals(noise, mode: str, samples: dict, strength: float, device: str) -> np.ndarray:
    """normalize(n - s grad_s v) at the samples, from the core's gradient output."""
    p, n, fp = samples["p"], samples["n"], samples["footprint"]
    if mode == "solid":
        g = noise.evaluate(p, footprint=fp, mode="solid", device=device, output="gradient")
        g = g.astype(np.float64)
        g_s = g - np.sum(g * n, axis=1, keepdims=True) * n
    else:
        g = noise.evaluate(p, n, footprint=fp, mode="surface", device=device, output="gradient")
        frames = [analytic.tangent_frame(row) for row in n]
        t1 = np.array([f[0] for f in frames])
        t2 = np.array([f[1] for f in frames])
        g_s = g[:, :1].astype(np.float64) * t1 + g[:, 1:2].astype(np.float64) * t2
    return _unit(n - strength * g_s)


def decode_tangent_space(rgb: np.ndarray, t, w, n) -> np.ndarray:
    """A glTF viewer's decode of normal-map texels rgb (k, 3) uint8 in the frame
    (T, B = w (N x T), N): normalize(c0 T + c1 B + c2 N), c = 2 rgb / 255 - 1."""
    c = rgb.astype(np.float64) / 255.0 * 2.0 - 1.0
    b = w[:, None] * np.cross(n, t)
    return _unit(c[:, :1] * t + c[:, 1:2] * b + c[:, 2:3] * n)


def angles(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angles (radians) between rows of unit vectors."""
    return np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), np.sum(a * b, axis=1))


def replace_image(data: bytes, image_index: int, png: bytes) -> bytes:
    """The GLB with image `image_index` replaced by `png` (a deliberately broken map)."""
    gltf = pygltflib.GLTF2.load_from_bytes(data)
    blob = bytearray(gltf.binary_blob())
    while len(blob) % 4:
        blob.append(0)
    gltf.bufferViews.append(
        pygltflib.BufferView(buffer=0, byteOffset=len(blob), byteLength=len(png))
    )
    blob += png
    gltf.images[image_index].bufferView = len(gltf.bufferViews) - 1
    gltf.buffers[0].byteLength = len(blob)
    gltf.set_binary_blob(bytes(blob))
    return b"".join(gltf.save_to_bytes())


def png_rgb(pixels: np.ndarray) -> bytes:
    """(H, W, 3) uint8 as PNG bytes (imagecodecs)."""
    import imagecodecs

    return imagecodecs.png_encode(np.ascontiguousarray(pixels))


def flip_tangent_w(data: bytes) -> bytes:
    """The GLB with every TANGENT's w negated (a wrong handedness)."""
    gltf = pygltflib.GLTF2.load_from_bytes(data)
    blob = bytearray(gltf.binary_blob())
    acc = gltf.accessors[gltf.meshes[0].primitives[0].attributes.TANGENT]
    view = gltf.bufferViews[acc.bufferView]
    start = (view.byteOffset or 0) + (acc.byteOffset or 0)
    t = np.frombuffer(bytes(blob[start : start + 16 * acc.count]), dtype="<f4").reshape(-1, 4)
    t = t.copy()
    t[:, 3] *= -1.0
    blob[start : start + 16 * acc.count] = t.tobytes()
    gltf.set_binary_blob(bytes(blob))
    return b"".join(gltf.save_to_bytes())


__all__ = [
    "NOISE",
    "sphere_obj",
    "angles",
    "bumped_normals",
    "decode_png",
    "decode_tangent_space",
    "flip_tangent_w",
    "png_rgb",
    "read_glb",
    "read_glb_objects",
    "replace_image",
    "surface_samples",
    "texel_centres",
]

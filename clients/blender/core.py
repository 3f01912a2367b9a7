"""What the extension sends and what it makes of the answers, without Blender in it.

Blender's side (`blend.py`) reads a mesh into numpy arrays and writes results back; this
module sits between those arrays and the service: mesh files in Blender's own vertex
order (a PLY for per-vertex values, a GLB for bakes), the noise parameters of a preset
(only the fields that differ from the service's schema defaults travel, as the designer
page sends them), the designer page's "link to this state", a camera from Blender's
active camera, the textures and UVs inside a baked GLB (the service's unwrap of a mesh
without UVs, as a UV per Blender loop), the tiles of a UDIM bake's zip, the service's
problem details as one line, and the preview's mesh stored on the service once and named
by id after that. It imports numpy only (and calls the client it is handed), so that its
tests need neither Blender nor a service.
"""

from __future__ import annotations

import hashlib
import json
import math
import struct
import threading
import urllib.parse
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

# the OpenAPI schema's NoiseParams fields the panel offers as plain controls; the
# others (period, tile_size: a number, a list or nothing) are typed as text, and
# `transform` is the panel's `scale` plus the object's own transform
TEXT_FIELDS = ("period", "tile_size")
INT32_MAX = 2**31 - 1
Z_UP = "+z"  # Blender's up axis: meshes go up in its coordinates, said so in `up`


# -- mesh files ------------------------------------------------------------------------------


@dataclass
class MeshArrays:
    """One object's mesh as the service reads it, in object space.

    positions : (V, 3) float32, Blender's vertices in their order (PLY) or its face
        corners (GLB: a corner's UV can differ between faces sharing a vertex)
    normals : (V, 3) float32
    triangles : (T, 3) uint32 over the rows above
    uvs : (V, 2) float32 or None, Blender's (v up)
    """

    name: str
    positions: np.ndarray
    normals: np.ndarray
    triangles: np.ndarray
    uvs: np.ndarray | None = None


def ply_bytes(mesh: MeshArrays) -> bytes:
    """A binary PLY of the mesh: file vertex k is Blender's vertex k (the service answers
    one value per file vertex in the file's order), +z up as Blender writes PLY."""
    v = len(mesh.positions)
    head = (
        "ply\nformat binary_little_endian 1.0\n"
        f"element vertex {v}\n"
        "property float x\nproperty float y\nproperty float z\n"
        "property float nx\nproperty float ny\nproperty float nz\n"
        f"element face {len(mesh.triangles)}\n"
        "property list uchar uint vertex_indices\nend_header\n"
    ).encode()
    verts = np.hstack([mesh.positions, mesh.normals]).astype("<f4")
    faces = np.zeros(len(mesh.triangles), dtype=[("n", "u1"), ("i", "<u4", (3,))])
    faces["n"] = 3
    faces["i"] = mesh.triangles
    return head + verts.tobytes() + faces.tobytes()


def _pad4(data: bytes, fill: bytes = b"\0") -> bytes:
    return data + fill * (-len(data) % 4)


def glb_bytes(meshes: Sequence[MeshArrays]) -> bytes:
    """A GLB with one node per mesh at the identity: the service sees object space as
    it is (the object's transform travels in the noise's `transform`, see
    `noise_params`). UVs are written with glTF's v down (1 - v)."""
    gltf: dict[str, Any] = {
        "asset": {"version": "2.0", "generator": "gabortex Blender extension"},
        "scene": 0,
        "scenes": [{"nodes": list(range(len(meshes)))}],
        "nodes": [],
        "meshes": [],
        "accessors": [],
        "bufferViews": [],
        "buffers": [],
    }
    blob = bytearray()

    def accessor(array: np.ndarray, kind: str, component: int, target: int) -> int:
        offset = len(blob)
        blob.extend(_pad4(array.tobytes()))
        gltf["bufferViews"].append(
            {"buffer": 0, "byteOffset": offset, "byteLength": array.nbytes, "target": target}
        )
        entry = {
            "bufferView": len(gltf["bufferViews"]) - 1,
            "componentType": component,
            "count": len(array),
            "type": kind,
        }
        if kind == "VEC3" and array.dtype == np.float32:
            entry["min"] = array.min(axis=0).tolist()
            entry["max"] = array.max(axis=0).tolist()
        gltf["accessors"].append(entry)
        return len(gltf["accessors"]) - 1

    for k, mesh in enumerate(meshes):
        attributes = {
            "POSITION": accessor(np.ascontiguousarray(mesh.positions, "<f4"), "VEC3", 5126, 34962),
            "NORMAL": accessor(np.ascontiguousarray(mesh.normals, "<f4"), "VEC3", 5126, 34962),
        }
        if mesh.uvs is not None:
            uv = np.array(mesh.uvs, dtype="<f4")
            uv[:, 1] = 1.0 - uv[:, 1]
            attributes["TEXCOORD_0"] = accessor(uv, "VEC2", 5126, 34962)
        indices = accessor(
            np.ascontiguousarray(mesh.triangles, "<u4").ravel(), "SCALAR", 5125, 34963
        )
        gltf["meshes"].append({"primitives": [{"attributes": attributes, "indices": indices}]})
        gltf["nodes"].append({"name": mesh.name, "mesh": k})
    gltf["buffers"].append({"byteLength": len(blob)})
    text = _pad4(json.dumps(gltf, separators=(",", ":")).encode(), b" ")
    body = bytes(blob)
    total = 12 + 8 + len(text) + 8 + len(body)
    return (
        struct.pack("<4sII", b"glTF", 2, total)
        + struct.pack("<I4s", len(text), b"JSON")
        + text
        + struct.pack("<I4s", len(body), b"BIN\0")
        + body
    )


def _glb_parts(glb: bytes) -> tuple[dict[str, Any], bytes]:
    """A GLB's JSON and its binary chunk."""
    if len(glb) < 12 or struct.unpack_from("<4s", glb, 0)[0] != b"glTF":
        raise ValueError("not a GLB answer")
    offset, chunks = 12, {}
    while offset + 8 <= len(glb):
        length, kind = struct.unpack_from("<I4s", glb, offset)
        chunks[kind] = glb[offset + 8 : offset + 8 + length]
        offset += 8 + length
    if b"JSON" not in chunks:
        raise ValueError("GLB answer: no JSON chunk")
    return json.loads(chunks[b"JSON"]), bytes(chunks.get(b"BIN\0", b""))


def glb_images(glb: bytes) -> dict[str, bytes]:
    """The images inside a GLB, by name (a baked answer holds `noise`, and `normal` when
    a normal map was asked for), as the bytes of their files."""
    gltf, blob = _glb_parts(glb)
    out = {}
    for k, image in enumerate(gltf.get("images", [])):
        view = gltf["bufferViews"][image["bufferView"]]
        start = view.get("byteOffset", 0)
        out[image.get("name") or f"image_{k}"] = blob[start : start + view["byteLength"]]
    return out


_COMPONENTS = {5120: "<i1", 5121: "<u1", 5122: "<i2", 5123: "<u2", 5125: "<u4", 5126: "<f4"}
_WIDTHS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}


def _accessor(gltf: Mapping[str, Any], blob: bytes, index: int) -> np.ndarray:
    """An accessor's elements as (count, width) (strided views and normalised integers
    read as glTF defines them)."""
    acc = gltf["accessors"][index]
    dtype, width = np.dtype(_COMPONENTS[acc["componentType"]]), _WIDTHS[acc["type"]]
    count = acc["count"]
    if "bufferView" not in acc:  # all zeros, as glTF says
        return np.zeros((count, width), dtype)
    view = gltf["bufferViews"][acc["bufferView"]]
    start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
    stride = view.get("byteStride") or dtype.itemsize * width
    if count and start + stride * (count - 1) + dtype.itemsize * width > len(blob):
        raise ValueError(f"GLB answer: accessor {index} runs past the binary chunk")
    out = np.ndarray((count, width), dtype, blob, start, (stride, dtype.itemsize))
    if acc.get("normalized") and dtype.kind in "iu":
        return np.maximum(out / np.iinfo(dtype).max, -1.0).astype(np.float32)
    return out.copy()


def glb_meshes(glb: bytes) -> list[MeshArrays]:
    """The meshes inside a GLB in the file's order, each with its own name, as arrays
    over its vertices: positions, normals (zeros where the file has none), triangles in
    the file's order and the UVs (TEXCOORD_0, Blender's v up: 1 - glTF's v; None where
    the file has none). A mesh of several triangle primitives is one, their vertices in
    turn. What a bake's GLB answer holds after the service unwrapped an upload without
    UVs: its triangle t is the upload's triangle t, split along the new seams."""
    gltf, blob = _glb_parts(glb)
    out = []
    for k, gmesh in enumerate(gltf.get("meshes", [])):
        positions, normals, triangles, uvs, base = [], [], [], [], 0
        for prim in gmesh["primitives"]:
            if prim.get("mode", 4) != 4:
                raise ValueError(f"GLB answer: mesh {k} has a primitive of other than triangles")
            attrs = prim["attributes"]
            p = _accessor(gltf, blob, attrs["POSITION"]).astype(np.float32)
            n = len(p)
            positions.append(p)
            normals.append(
                _accessor(gltf, blob, attrs["NORMAL"]).astype(np.float32)
                if "NORMAL" in attrs
                else np.zeros((n, 3), np.float32)
            )
            if "TEXCOORD_0" in attrs:
                uv = _accessor(gltf, blob, attrs["TEXCOORD_0"]).astype(np.float32)
                uv[:, 1] = 1.0 - uv[:, 1]
                uvs.append(uv)
            if "indices" in prim:
                t = _accessor(gltf, blob, prim["indices"]).reshape(-1, 3).astype(np.uint32)
            else:
                t = np.arange(n, dtype=np.uint32).reshape(-1, 3)
            if t.size and int(t.max()) >= n:
                raise ValueError(f"GLB answer: mesh {k} has an index past its vertices")
            triangles.append(t + base)
            base += n
        out.append(
            MeshArrays(
                gmesh.get("name") or f"mesh_{k}",
                np.concatenate(positions),
                np.concatenate(normals),
                np.concatenate(triangles),
                np.concatenate(uvs) if len(uvs) == len(positions) else None,
            )
        )
    return out


def loop_uvs(loops: np.ndarray, corner_uvs: np.ndarray, count: int) -> np.ndarray:
    """(count, 2) float32: one UV per Blender loop from one per triangle corner.

    loops : (T, 3) the loop of each corner (Blender's loop triangles, in order)
    corner_uvs : (T, 3, 2) the UV of each corner (an unwrapped answer's, v up)
    A loop is a face's corner, and an n-gon's triangles share loops: where the service's
    seam runs between two triangles of one face, the shared loop keeps the UV of the
    first of them (in loop-triangle order), and the other triangle stretches across the
    seam. Loops in no triangle (none, for faces of 3 or more corners) stay at 0.
    """
    flat = np.asarray(loops, np.int64).ravel()
    uv = np.asarray(corner_uvs, np.float32).reshape(-1, 2)
    if len(flat) != len(uv):
        raise ValueError(f"{len(uv) // 3} corner UV triangles for {len(flat) // 3} triangles")
    _, first = np.unique(flat, return_index=True)
    out = np.zeros((count, 2), np.float32)
    out[flat[first]] = uv[first]
    return out


def udim_tiles(files: Mapping[str, bytes]) -> dict[str, dict[int, bytes]]:
    """A UDIM bake's zip files (`Content.files()`) by map and tile, read from its
    `bake.json`: {"noise": {1001: png bytes, ...}, "normal": {...}} (normal only when
    the bake has a normal map)."""
    if "bake.json" not in files:
        raise ValueError("UDIM answer: no bake.json in the zip")
    manifest = json.loads(files["bake.json"])
    out: dict[str, dict[int, bytes]] = {"noise": {}}
    for tile in manifest.get("tiles", []):
        for role, key in (("noise", "file"), ("normal", "normal_file")):
            if tile.get(key):
                if tile[key] not in files:
                    raise ValueError(f"UDIM answer: bake.json names {tile[key]}, not in the zip")
                out.setdefault(role, {})[int(tile["udim"])] = files[tile[key]]
    if not out["noise"]:
        raise ValueError("UDIM answer: no tiles")
    return out


# -- the noise preset --------------------------------------------------------------------------


@dataclass
class FieldSpec:
    """One control of the preset, as the service's schema describes its field.

    kind : "enum", "float", "int", "bool", "vector" or "text"
    options : default, min, max, items (enum), size (vector), description
    """

    name: str
    kind: str
    options: dict[str, Any]


def _non_null(prop: Mapping[str, Any]) -> Mapping[str, Any] | None:
    """A nullable property's one schema (anyOf [X, null]), None when it has several."""
    if "anyOf" not in prop:
        return prop
    kinds = [p for p in prop["anyOf"] if p.get("type") != "null"]
    return {**prop, **kinds[0]} if len(kinds) == 1 and "$ref" not in kinds[0] else None


def preset_fields(openapi: Mapping[str, Any], info: Mapping[str, Any]) -> list[FieldSpec]:
    """The preset's controls from the service: NoiseParams' fields with their defaults and
    bounds (capped by `/v1/info`'s limits), the noise types this build has, plus `scale`
    (the designer's transform: one number or three).

    Exclusive minimums become Blender's (inclusive) minimum: a value on the bound goes up
    and the service's 422 names the field, rather than the panel inventing an epsilon.
    """
    schemas = openapi["components"]["schemas"]
    limits = info.get("limits", {})
    caps = {"impulses": limits.get("max_impulses"), "octaves": limits.get("max_octaves")}
    specs = []
    for name, raw in schemas["NoiseParams"]["properties"].items():
        if name == "transform":
            continue
        prop = _non_null(raw)
        description = raw.get("description", "")
        if prop is None or name in TEXT_FIELDS or "anyOf" in raw:
            specs.append(FieldSpec(name, "text", {"default": "", "description": description}))
            continue
        default = prop.get("default")
        if "enum" in prop:
            items = list(prop["enum"])
            if name == "type":
                items = [t for t in items if t in info.get("noise_types", items)]
            specs.append(FieldSpec(name, "enum", {"items": items, "default": default}))
            continue
        kind = {"number": "float", "integer": "int", "boolean": "bool", "array": "vector"}[
            prop["type"]
        ]
        options: dict[str, Any] = {"default": default, "description": description}
        if kind == "vector":
            options["size"] = prop.get("minItems", len(default))
        if kind in ("float", "int"):
            lo = prop.get("minimum", prop.get("exclusiveMinimum"))
            hi = prop.get("maximum", prop.get("exclusiveMaximum"))
            if caps.get(name) is not None:
                hi = min(hi, caps[name]) if hi is not None else caps[name]
            if kind == "int" and hi is not None:
                hi = min(int(hi), INT32_MAX)  # Blender's integers are 32-bit
            options.update({k: v for k, v in (("min", lo), ("max", hi)) if v is not None})
        specs.append(FieldSpec(name, kind, options))
    specs.append(
        FieldSpec(
            "scale",
            "text",
            {"default": "", "description": "Noise transform scale: a number or x,y,z"},
        )
    )
    return specs


def parse_numbers(text: str) -> float | list[float] | str | None:
    """Numbers from "a" or "a,b,c"; None when empty; the text itself when unreadable (so
    that the service, not the panel, says what is wrong with it)."""
    parts = [p for p in text.replace(",", " ").split() if p]
    if not parts:
        return None
    try:
        numbers = [float(p) for p in parts]
    except ValueError:
        return text
    numbers = [
        int(x) if x.is_integer() and "." not in p else x
        for x, p in zip(numbers, parts, strict=True)
    ]
    return numbers[0] if len(numbers) == 1 else numbers


def format_numbers(value: Any) -> str:
    if value is None:
        return ""
    return ",".join(str(v) for v in (value if isinstance(value, (list, tuple)) else [value]))


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, (list, tuple)) or isinstance(b, (list, tuple)):
        return isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)) and list(a) == list(b)
    if isinstance(a, float) or isinstance(b, float):
        return a is not None and b is not None and math.isclose(a, b, rel_tol=1e-6)
    return a == b


def noise_params(
    values: Mapping[str, Any],
    specs: Sequence[FieldSpec],
    space_from_file: np.ndarray | None = None,
) -> dict[str, Any]:
    """The request's `noise`: the fields whose values differ from the schema defaults,
    and the transform from the file's coordinates to noise space.

    values : the preset's values by field name (text fields as typed)
    space_from_file : (4, 4), applied to the file's points before the preset's scale:
        an object's world transform when its noise lives in world space (continuous
        across objects), or the inverse of one when a world-space file (a preview)
        wears the noise of that object's space; None: the file's own coordinates
    """
    noise: dict[str, Any] = {}
    for spec in specs:
        value = values.get(spec.name)
        if spec.kind == "text":
            value = parse_numbers(value or "")
            if value is None:
                continue
        elif spec.kind == "vector":
            value = [float(x) for x in value]
        if spec.name == "scale" or _same(value, spec.options.get("default")):
            continue
        noise[spec.name] = value
    scale = parse_numbers(values.get("scale") or "")
    if space_from_file is None:
        if scale is not None:
            noise["transform"] = {"scale": scale}
        return noise
    s = np.ones(3) if scale is None else np.broadcast_to(np.asarray(scale, float), (3,))
    matrix = np.diag([*s, 1.0]) @ np.asarray(space_from_file, float)
    noise["transform"] = {"matrix": matrix.tolist()}
    return noise


def designer_state(link: str) -> dict[str, Any]:
    """The noise of a designer page's "link to this state" (`.../designer/#state=<JSON>`,
    or the JSON itself), in preset form: the designer's transform {scale} as `scale`.

    Raises ValueError naming what could not be read.
    """
    text = link.strip()
    if not text.startswith("{"):
        fragment = urllib.parse.urlsplit(text).fragment or text
        found = urllib.parse.parse_qs(fragment).get("state")
        if not found:
            raise ValueError("designer link: no #state=... in it")
        text = found[0]
    try:
        state = json.loads(text)
    except ValueError as exc:
        raise ValueError(f"designer link: the state is not JSON ({exc})") from None
    noise = state.get("noise") if isinstance(state, dict) else None
    if not isinstance(noise, dict):
        raise ValueError("designer link: the state has no noise object")
    out = {k: v for k, v in noise.items() if k != "transform"}
    transform = noise.get("transform")
    if isinstance(transform, dict) and transform.get("scale") is not None:
        out["scale"] = format_numbers(transform["scale"])
    return out


# -- camera, colours, errors -------------------------------------------------------------------


def camera_params(
    world_from_camera: np.ndarray, fov_y: float, width: int, height: int
) -> dict[str, Any]:
    """The service's pinhole camera from Blender's: it looks down its local -z with +y
    up; `fov_y` is the vertical field of view in radians."""
    m = np.asarray(world_from_camera, float)
    position = m[:3, 3]
    forward = -m[:3, 2] / np.linalg.norm(m[:3, 2])
    up = m[:3, 1] / np.linalg.norm(m[:3, 1])
    return {
        "position": position.tolist(),
        "look_at": (position + forward).tolist(),
        "up": up.tolist(),
        "fov_deg": math.degrees(fov_y),
        "width": int(width),
        "height": int(height),
    }


def vertical_fov(angle: float, sensor_fit: str, width: int, height: int) -> float:
    """Blender's camera angle (along the fitted sensor axis) as a vertical angle."""
    horizontal = sensor_fit == "HORIZONTAL" or (sensor_fit == "AUTO" and width >= height)
    if not horizontal:
        return angle
    return 2.0 * math.atan(math.tan(angle / 2.0) * height / width)


def display_colors(values: np.ndarray) -> np.ndarray:
    """(V, 4) float32 RGBA to look at: a scalar output grey over its own range, a gradient
    as 1/2 + g / (2 max |g|) per axis. The float attribute keeps the exact values."""
    v = np.asarray(values, dtype=np.float32)
    if v.ndim == 1:
        lo, hi = float(v.min(initial=0.0)), float(v.max(initial=0.0))
        grey = (v - lo) / (hi - lo) if hi > lo else np.full_like(v, 0.5)
        rgb = np.repeat(grey[:, None], 3, axis=1)
    else:
        scale = float(np.abs(v).max(initial=0.0)) or 1.0
        rgb = np.zeros((len(v), 3), np.float32)
        rgb[:, : v.shape[1]] = 0.5 + v / (2.0 * scale)
    return np.hstack([rgb, np.ones((len(v), 1), np.float32)]).astype(np.float32)


def problem_text(exc: BaseException) -> str:
    """One line for the status bar from a client error: status, title, the detail (which
    names the field: "noise.frequency: Input should be greater than 0")."""
    status = getattr(exc, "status", None)
    title = getattr(exc, "title", None)
    detail = getattr(exc, "detail", None) or str(exc)
    head = " ".join(str(x) for x in (status, title) if x)
    field = getattr(exc, "field", None)
    if field and field not in detail:
        detail = f"{field}: {detail}"
    return f"{head}: {detail}" if head else detail


# -- the stored preview mesh -------------------------------------------------------------------


def server_key(url: str, api_key: str | None) -> tuple[str, str]:
    """Which service and whose share a stored mesh lives in: the URL and a digest of the
    API key (the key itself stays in the preferences)."""
    digest = hashlib.sha256((api_key or "").encode()).hexdigest()
    return url.rstrip("/"), digest


def names_mesh_id(exc: BaseException) -> bool:
    """Whether an error says the service no longer has the stored mesh a request named
    (it expired, was deleted, or the service restarted): a 422 naming `mesh_id`, at the
    submission or as the job's failure."""
    if getattr(exc, "status", None) != 422:
        return False
    errors = [e for e in getattr(exc, "errors", None) or [] if isinstance(e, Mapping)]
    return "mesh_id" in [getattr(exc, "field", None), *(e.get("field") for e in errors)]


class StoredMeshes:
    """The last mesh file each service was sent, kept there and named by id after that.

    An artist previews the same objects many times, moving the camera or changing the
    noise: the file goes up once (`store_mesh`), and each render names its id. Per server
    (`server_key`) one mesh is held, keyed by a hash of its bytes; other bytes store the
    new file and delete the old copy (best effort: one left behind expires). A store that
    fails renders by upload as before: a service without the route (404/405) is not asked
    again for the rest of the session, any other failure (a full share, a refused file, no
    connection) is tried again at the next render. Safe to share between threads: the
    store decision for a server is taken under one lock, the renders run outside it.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._held: dict[tuple[str, str], tuple[str, Any]] = {}  # server -> (digest, stored)
        self._no_route: set[tuple[str, str]] = set()

    def held(self, server: tuple[str, str]) -> Any | None:
        """The `StoredMesh` held for `server`, None when none is."""
        with self._lock:
            entry = self._held.get(server)
        return entry[1] if entry else None

    def send(
        self,
        gt: Any,
        server: tuple[str, str],
        data: bytes,
        mesh_format: str,
        request: Callable[[Any, str | None], Any],
    ) -> Any:
        """request(mesh, mesh_format)'s answer, the mesh by its stored copy where the
        service keeps one (mesh_format None), else the file itself (`data`, `mesh_format`).

        gt : a `gabortex_client.Client` for `server`
        A render that says the copy is gone (`names_mesh_id`) stores the file again and
        tries once more by id; then it uploads. Other errors of `request` are raised.
        """
        digest = hashlib.sha256(data).hexdigest()
        for _ in range(2):
            stored = self._stored(gt, server, digest, data, mesh_format)
            if stored is None:
                break
            try:
                return request(stored, None)
            except Exception as exc:
                if not names_mesh_id(exc):
                    raise
                self._forget(server, stored)
        return request(data, mesh_format)

    def _stored(
        self, gt: Any, server: tuple[str, str], digest: str, data: bytes, mesh_format: str
    ) -> Any | None:
        with self._lock:
            if server in self._no_route:
                return None
            entry = self._held.get(server)
            if entry is not None and entry[0] == digest:
                return entry[1]
            if entry is not None:  # freed first: the share may be full
                del self._held[server]
                try:
                    gt.delete_mesh(entry[1])
                except Exception:  # expired already, or unreachable: it expires there
                    pass
            try:
                stored = gt.store_mesh(data, mesh_format=mesh_format)
            except Exception as exc:
                if getattr(exc, "status", None) in (404, 405):  # a service without the route
                    self._no_route.add(server)
                return None
            self._held[server] = (digest, stored)
            return stored

    def _forget(self, server: tuple[str, str], stored: Any) -> None:
        with self._lock:
            entry = self._held.get(server)
            if entry is not None and entry[1] == stored:
                del self._held[server]


# the previews' stored meshes for this Blender session
PREVIEW_MESHES = StoredMeshes()

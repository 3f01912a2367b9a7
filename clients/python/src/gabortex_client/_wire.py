"""What travels: requests as `Call`s (no I/O here), arrays as .npy, meshes as file parts.

Both clients turn a method call into a `Call` (method, path, body, how to read the
answer) and run it with their own transport, so the sync and async clients cannot
drift apart. Arrays above a size threshold travel as multipart `.npy` parts (and come
back as `.npy`, Accept application/x-npy): exact, compact, and no JSON lists of millions
of floats on either side; small ones go as JSON, readable in logs.
"""

from __future__ import annotations

import dataclasses
import io
import json
import os
from collections.abc import Callable, Mapping
from typing import Any

import httpx
import numpy as np

from ._models import Content, JobEvent

NPY = "application/x-npy"
PLY = "application/x-ply"
GLB = "model/gltf-binary"
USDZ = "model/vnd.usdz+zip"
USDA = "model/vnd.usda"
JSON = "application/json"
PIECE = 1 << 20  # bytes per piece of a large raw body (`Call.request_kwargs`)
MESH_FORMATS = ("obj", "ply", "stl", "off", "glb", "gltf")
MESH_TYPES = {"obj": "text/plain", "ply": PLY, "stl": "model/stl", "off": "text/plain", "glb": GLB}


@dataclasses.dataclass
class Call:
    """One request and how to read its answer.

    `parse` turns the final successful response into the method's result; when
    `jobs` is true a 202 answer is a job whose result is read by the same `parse`.
    """

    method: str
    path: str
    parse: Callable[[httpx.Response], Any]
    json: Any = None
    data: dict[str, Any] | None = None
    files: dict[str, Any] | None = None
    content: bytes | None = None  # a raw body (its content-type in headers)
    params: dict[str, Any] | None = None  # query parameters
    headers: dict[str, str] = dataclasses.field(default_factory=dict)
    jobs: bool = False

    def request_kwargs(self, pieces: bool = False) -> dict[str, Any]:
        """httpx's keyword arguments. pieces : a large raw body as 1 MiB views of itself
        with its Content-Length (for the sync client: httpcore's sync socket writes slice
        the rest of a whole-bytes body after every send, a copy per send that makes a
        100 MB body take seconds on loopback)."""
        kwargs: dict[str, Any] = {"headers": self.headers}
        if pieces and self.content is not None and len(self.content) > PIECE:
            view = memoryview(self.content)
            kwargs["headers"] = {**self.headers, "content-length": str(len(view))}
            kwargs["content"] = [view[k : k + PIECE] for k in range(0, len(view), PIECE)]
        if self.json is not None:
            kwargs["json"] = self.json
        if self.data is not None:
            kwargs["data"] = self.data
        if self.files is not None:
            kwargs["files"] = self.files
        if self.content is not None and "content" not in kwargs:
            kwargs["content"] = self.content
        if self.params is not None:
            kwargs["params"] = self.params
        return kwargs


# -- arrays ----------------------------------------------------------------------------------


def to_npy(arr: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(arr), allow_pickle=False)
    return buf.getvalue()


def to_records_npy(arrays: Mapping[str, np.ndarray]) -> bytes:
    """Arrays of one length as one structured .npy: a field per array (its name, dtype and
    per-row shape), the raw body `POST /v1/noise/points` views field by field."""
    n = len(next(iter(arrays.values())))
    records = np.empty(n, dtype=[(k, v.dtype, v.shape[1:]) for k, v in arrays.items()])
    for k, v in arrays.items():
        records[k] = v
    return to_npy(records)


def from_npy(data: bytes) -> np.ndarray:
    return np.asarray(np.load(io.BytesIO(data), allow_pickle=False))


def values_of(response: httpx.Response) -> np.ndarray:
    """(N,) float32 values, or (N, k) for a vector output, from a JSON {"values": [...]}
    (lists of k numbers for (N, k)) or an .npy answer."""
    if response.headers.get("content-type", "").startswith(NPY):
        return from_npy(response.content).astype(np.float32, copy=False)
    return np.asarray(response.json()["values"], dtype=np.float32)


def content_of(response: httpx.Response) -> Content:
    ctype = response.headers.get("content-type", "application/octet-stream")
    return Content(response.content, ctype.split(";")[0].strip(), response.headers)


def json_of(response: httpx.Response) -> Any:
    return response.json()


# -- meshes ----------------------------------------------------------------------------------


def sniff_mesh_format(data: bytes) -> str | None:
    """The format of mesh bytes from their first bytes, where it shows."""
    head = data[:512].lstrip()
    if head.startswith(b"glTF"):
        return "glb"
    if head.startswith(b"{") and b'"asset"' in data[:4096]:
        return "gltf"  # glTF JSON (its buffers embedded as data URIs)
    if head.startswith(b"ply"):
        return "ply"
    if head.startswith(b"OFF") or head.startswith(b"COFF") or head.startswith(b"NOFF"):
        return "off"
    if len(data) >= 84 and len(data) == 84 + 50 * int.from_bytes(data[80:84], "little"):
        return "stl"  # binary STL: 80-byte header, triangle count, 50 bytes a triangle
    if head.startswith(b"solid"):
        return "stl"
    for line in head.splitlines():
        tokens = line.split(maxsplit=1)
        if not tokens or tokens[0].startswith(b"#"):
            continue
        return "obj" if tokens[0] in _OBJ_TOKENS else None
    return None


_OBJ_TOKENS = {b"v", b"vn", b"vt", b"f", b"o", b"g", b"s", b"mtllib", b"usemtl"}


def mesh_part(mesh: Any, format: str | None = None) -> tuple[str, bytes, str]:
    """A multipart file tuple (name.ext, bytes, media type) for a mesh.

    mesh : a path (str or os.PathLike), bytes, a binary file object, or a trimesh
        Trimesh/Scene (exported to PLY, or GLB for scenes; trimesh is imported only by
        the caller who has such an object).
    format : "obj" | "ply" | "stl" | "off" | "glb" | "gltf"; defaults to the path's extension or
        what the bytes start with. The service reads the format from the part's name.
    """
    fmt = format.lower().lstrip(".") if format else None
    if isinstance(mesh, (str, os.PathLike)):
        path = os.fspath(mesh)
        with open(path, "rb") as f:
            data = f.read()
        ext = os.path.splitext(path)[1].lower().lstrip(".")
        fmt = fmt or ext or sniff_mesh_format(data)
    elif isinstance(mesh, (bytes, bytearray, memoryview)):
        data = bytes(mesh)
        fmt = fmt or sniff_mesh_format(data)
    elif hasattr(mesh, "read"):
        data = mesh.read()
        name = getattr(mesh, "name", "")
        ext = os.path.splitext(name)[1].lower().lstrip(".") if isinstance(name, str) else ""
        fmt = fmt or ext or sniff_mesh_format(data)
    elif type(mesh).__module__.startswith("trimesh") and hasattr(mesh, "export"):
        is_scene = type(mesh).__name__ == "Scene"
        fmt = fmt or ("glb" if is_scene else "ply")
        data = mesh.export(file_type=fmt)
        if isinstance(data, str):
            data = data.encode()
    else:
        raise TypeError(
            f"mesh: expected a path, bytes, a file object or a trimesh object, "
            f"got {type(mesh).__name__}"
        )
    if fmt not in MESH_FORMATS:
        raise ValueError(
            f"mesh: cannot tell the format ({fmt or 'unknown'}); pass format= one of "
            f"{', '.join(MESH_FORMATS)}"
        )
    return f"mesh.{fmt}", data, MESH_TYPES[fmt]


def params_part(params: Mapping[str, Any]) -> str:
    return json.dumps(params, separators=(",", ":"), allow_nan=False)


# -- server-sent events ----------------------------------------------------------------------


class SSEDecoder:
    """Incremental text/event-stream parser: feed lines, get (event, data, id) per event."""

    def __init__(self) -> None:
        self._event = ""
        self._data: list[str] = []
        self._id: str | None = None

    def feed(self, line: str) -> tuple[str, str, str | None] | None:
        """One line without its end; returns a finished (event, data, id) or None."""
        if line == "":
            if not self._data and not self._event:
                return None
            out = (self._event or "message", "\n".join(self._data), self._id)
            self._event, self._data = "", []
            return out
        if line.startswith(":"):
            return None
        name, _, value = line.partition(":")
        value = value[1:] if value.startswith(" ") else value
        if name == "event":
            self._event = value
        elif name == "data":
            self._data.append(value)
        elif name == "id":
            self._id = value
        return None

    def events(self, line: str) -> list[JobEvent]:
        """One line without its end; the job event it finishes, if any (data as JSON
        when it parses)."""
        out = self.feed(line)
        return [] if out is None else [JobEvent(out[0], decode_data(out[1]), out[2])]


def decode_data(data: str) -> Any:
    try:
        return json.loads(data)
    except ValueError:
        return data

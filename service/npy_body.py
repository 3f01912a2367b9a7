"""`POST /v1/noise/points` with one raw `.npy` array as the whole body.

Multipart costs a large upload three times over: the parser's pass over every byte (it
looks for the boundary), the spooled temporary file it writes each part to, and
`np.load`'s copy back out of it. A body that is the `.npy` file itself
(`Content-Type: application/x-npy`) needs none of that: the body is read once into one
buffer of its announced length, and the points are a numpy view of that buffer after the
`.npy` header. Only points travel this way (the mode's other arrays need multipart); the
`PointsParams` JSON rides in the `params` query parameter.
"""

from __future__ import annotations

import io
import math

import numpy as np
from fastapi import Request

from .decoding import parse_json, validate
from .limits import check_count
from .problems import Problem
from .schemas import PointsParams

NPY = "application/x-npy"
# an .npy header is a few hundred bytes; numpy's own reader refuses past 10000
MAX_HEADER = 10_000


async def read_body(request: Request) -> bytearray:
    """The whole body in one buffer: allocated once at Content-Length when the request
    announces it (the body-size middleware has bounded it), grown otherwise."""
    length = request.headers.get("content-length", "")
    if length.isdigit():
        buf = bytearray(int(length))
        view = memoryview(buf)
        seen = 0
        async for piece in request.stream():
            end = seen + len(piece)
            if end > len(buf):
                raise Problem(400, "body: longer than its Content-Length", field="body")
            view[seen:end] = piece
            seen = end
        if seen != len(buf):
            raise Problem(400, "body: shorter than its Content-Length", field="body")
        return buf
    buf = bytearray()
    async for piece in request.stream():
        buf += piece
    return buf


def npy_view(buf: bytearray, field: str) -> np.ndarray:
    """The numeric array an .npy file in `buf` holds, as a view of `buf` (no copy).

    Refuses (422 naming `field`) what `np.load(allow_pickle=False)` would, plus non-numeric
    dtypes and a data length that does not match the header's shape.
    """
    head = io.BytesIO(bytes(memoryview(buf)[: MAX_HEADER + 16]))
    try:
        major, _ = np.lib.format.read_magic(head)
        if major == 1:
            shape, fortran, dtype = np.lib.format.read_array_header_1_0(head)
        elif major in (2, 3):
            shape, fortran, dtype = np.lib.format.read_array_header_2_0(head)
        else:
            raise ValueError(f"unsupported .npy version {major}")
    except Exception as exc:
        raise Problem(422, f"{field}: not a readable .npy array ({exc})", field=field) from exc
    if dtype.hasobject or dtype.kind not in "fiu":
        raise Problem(422, f"{field}: expected a numeric .npy array", field=field)
    offset = head.tell()
    count = math.prod(shape)
    if len(buf) - offset != count * dtype.itemsize:
        raise Problem(
            422,
            f"{field}: .npy data is {len(buf) - offset} bytes, its header says "
            f"{count * dtype.itemsize} ({shape} {dtype})",
            field=field,
        )
    flat = np.frombuffer(buf, dtype=dtype, count=count, offset=offset)
    return flat.reshape(shape, order="F" if fortran else "C")


async def read_points_npy(request: Request, max_points: int):
    """(PointsParams, points, None, None) from an application/x-npy request."""
    raw = request.query_params.get("params")
    params = (
        PointsParams()
        if raw is None
        else validate(PointsParams, parse_json(raw, "params"), "params")
    )
    buf = await read_body(request)
    points = npy_view(buf, "points")
    if points.ndim:
        check_count(points.shape[0], max_points, "points", "points")
    return params, points, None, None

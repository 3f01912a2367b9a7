"""`POST /v1/noise/points` with one raw `.npy` array as the whole body.

Multipart costs a large upload three times over: the parser's pass over every byte (it
looks for the boundary), the spooled temporary file it writes each part to, and
`np.load`'s copy back out of it. A body that is the `.npy` file itself
(`Content-Type: application/x-npy`) needs none of that: the body is read once into one
buffer of its announced length, and the points are a numpy view of that buffer after the
`.npy` header. The `PointsParams` JSON rides in the `params` query parameter.

The body is either the points alone, (N, d) numeric, or one *structured* array of N
records whose fields are the request's arrays: `points` (d,), optionally `normals` (3,)
and `footprint` (d, 2) (numpy: `np.dtype([("points", "<f4", (3,)), ("footprint", "<f4",
(3, 2))])`), so that a filtered request too is one array, every input a strided view of
the body. A field outside those three, a missing `points` or a field of another shape is
a 422 naming the field.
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


async def read_body(request: Request, array: bool = False) -> bytearray | np.ndarray:
    """The whole body in one buffer: allocated once at Content-Length when the request
    announces it (the body-size middleware has bounded it), grown otherwise.

    array : the buffer as a uint8 numpy array rather than a bytearray (for bodies that are
    only viewed, not searched): numpy neither zero-fills it first nor faults it in 4 KiB
    pages (it asks for huge pages), which fills a 144 MB body 2-4x faster here.
    """
    length = request.headers.get("content-length", "")
    if length.isdigit():
        buf = np.empty(int(length), np.uint8) if array else bytearray(int(length))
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


POINT_ARRAYS = ("points", "normals", "footprint")


def _check_fields(dtype: np.dtype) -> None:
    """A structured points body's fields: the point arrays only, numeric, points present."""
    for name in dtype.names:
        if name not in POINT_ARRAYS:
            raise Problem(
                422,
                f"{name}: not a field of a points body (use {', '.join(POINT_ARRAYS)})",
                field=name,
            )
        base = dtype.fields[name][0].base
        if base.hasobject or base.kind not in "fiu":
            raise Problem(422, f"{name}: expected a numeric field, got {base}", field=name)
    if "points" not in dtype.names:
        raise Problem(422, "points: missing (a field of the structured .npy)", field="points")


def npy_view(buf, field: str, structured: bool = False) -> np.ndarray:
    """The numeric array an .npy file in `buf` (a bytearray or a view of one) holds, as a
    view of `buf` (no copy).

    Refuses (422 naming `field`) what `np.load(allow_pickle=False)` would, plus non-numeric
    dtypes and a data length that does not match the header's shape. structured : a
    structured dtype of point-array fields is accepted too (`_check_fields`).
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
    if structured and dtype.names is not None:
        _check_fields(dtype)
    elif dtype.hasobject or dtype.kind not in "fiu":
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
    # through a memoryview, so that the array's base (and a structured array's fields'
    # base) is this array and not the buffer's own (`decoding.records_within` reads it)
    flat = np.frombuffer(memoryview(buf), dtype=dtype, count=count, offset=offset)
    return flat.reshape(shape, order="F" if fortran else "C")


def point_fields(arr: np.ndarray):
    """(points, normals or None, footprint or None) of a points body: the array itself, or
    the fields of a structured one (views, no copies)."""
    if arr.dtype.names is None:
        return arr, None, None
    if arr.ndim != 1:
        raise Problem(
            422,
            f"points: a structured .npy body is one record per point, shape (N,), got {arr.shape}",
            field="points",
        )
    return tuple(arr[k] if k in arr.dtype.names else None for k in POINT_ARRAYS)


async def read_points_npy(request: Request, max_points: int):
    """(PointsParams, points, normals, footprint) from an application/x-npy request: the
    points alone, or a structured array of them and their normals and footprints."""
    raw = request.query_params.get("params")
    params = (
        PointsParams()
        if raw is None
        else validate(PointsParams, parse_json(raw, "params"), "params")
    )
    buf = await read_body(request, array=True)
    arr = npy_view(buf, "points", structured=True)
    if arr.ndim:
        check_count(arr.shape[0], max_points, "points", "points")
    return (params, *point_fields(arr))


# -- multipart, parsed in memory -------------------------------------------------------------


def split_multipart(body: bytearray, content_type: str, max_parts: int) -> dict:
    """name -> (filename or None, data) of each part of a multipart/form-data body.

    python-multipart's parser runs over the body in one call: its data callbacks then give
    spans of `body` itself, so a part's data is a view of it (no copy, no spooled file);
    the rare part whose data the parser hands out of its own buffer is joined. The first
    part of a repeated name counts; more than `max_parts` parts is a 413.
    """
    from python_multipart.multipart import MultipartParser, parse_options_header

    _, options = parse_options_header(content_type)
    boundary = options.get(b"boundary")
    if not boundary:
        raise Problem(400, "body: multipart without a boundary", field="body")
    parts: list = []  # [headers dict, [pieces]]
    header = [b"", b""]

    def on_part_begin():
        if len(parts) >= max_parts:
            raise Problem(413, f"body: more than {max_parts} multipart parts", field="body")
        parts.append([{}, []])

    def on_header_field(data, start, end):
        header[0] += data[start:end]

    def on_header_value(data, start, end):
        header[1] += data[start:end]

    def on_header_end():
        parts[-1][0][bytes(header[0]).lower()] = bytes(header[1])
        header[0], header[1] = b"", b""

    def on_part_data(data, start, end):
        parts[-1][1].append((data, start, end))

    parser = MultipartParser(
        boundary,
        {
            "on_part_begin": on_part_begin,
            "on_header_field": on_header_field,
            "on_header_value": on_header_value,
            "on_header_end": on_header_end,
            "on_part_data": on_part_data,
        },
    )
    try:
        parser.write(body)
        parser.finalize()
    except Problem:
        raise
    except Exception as exc:
        raise Problem(400, f"body: not a readable multipart body ({exc})", field="body") from exc
    out = {}
    whole = memoryview(body)
    for headers, pieces in parts:
        _, disposition = parse_options_header(headers.get(b"content-disposition", b""))
        name = disposition.get(b"name", b"").decode("latin-1")
        filename = disposition.get(b"filename")
        if len(pieces) == 1 and pieces[0][0] is body:
            data = whole[pieces[0][1] : pieces[0][2]]
        else:
            data = b"".join(bytes(d[s:e]) for d, s, e in pieces)
        out.setdefault(name, (filename, data))
    return out


async def read_points_multipart(request: Request, max_points: int, max_json_bytes: int):
    """(PointsParams, points, normals, footprint) from a multipart request of `params` JSON
    and `.npy` parts, every array a view of the body read once (`split_multipart`)."""
    import asyncio

    body = await read_body(request)

    def parse():  # passes over the whole body: not on the event loop
        parts = split_multipart(body, request.headers.get("content-type", ""), 7)
        params = PointsParams()
        if "params" in parts:
            raw = parts["params"][1]
            if len(raw) > max_json_bytes:
                raise Problem(
                    413,
                    f"params: {len(raw)} bytes of JSON, more than {max_json_bytes}",
                    field="params",
                )
            params = validate(PointsParams, parse_json(bytes(raw), "params"), "params")
        arrays = {}
        for name in POINT_ARRAYS:
            if name not in parts:
                continue
            filename, data = parts[name]
            if filename is None:
                raise Problem(422, f"{name}: expected an .npy file part", field=name)
            arrays[name] = npy_view(data, name)
            if name == "points" and arrays[name].ndim:
                check_count(arrays[name].shape[0], max_points, "points", "points")
        if "points" not in arrays:
            raise Problem(422, "points: missing (an .npy file part)", field="points")
        return params, arrays["points"], arrays.get("normals"), arrays.get("footprint")

    return await asyncio.to_thread(parse)

"""The points of `POST /v1/noise/points`: JSON, multipart with .npy parts, or one raw
`.npy` array as the whole body.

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

import asyncio
import io
import math
import time

import numpy as np
from fastapi import Request

from service.bodies.arrays import as_array, npy_problem
from service.bodies.json_body import params_part, parse_json, unsupported_type, validate
from service.bodies.multipart import BodyBuffer, announced_length, read_body, split_multipart
from service.edge.limits import check_count
from service.problems import Problem
from service.schemas import PointsParams, PointsRequest

NPY = "application/x-npy"
# an .npy header is a few hundred bytes; numpy's own reader refuses past 10000
MAX_HEADER = 10_000
NPY_HEADER_BYTES = MAX_HEADER + 16  # what `npy_view` reads for the header, at most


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


def npy_view(buf, field: str, structured: bool = False, offset: bool = False):
    """The numeric array an .npy file in `buf` (a bytearray or a view of one) holds, as a
    view of `buf` (no copy).

    Refuses (422 naming `field`) what `np.load(allow_pickle=False)` would, plus non-numeric
    dtypes and a data length that does not match the header's shape. structured : a
    structured dtype of point-array fields is accepted too (`_check_fields`). Only the
    first NPY_HEADER_BYTES are read (the data's length is `buf`'s): the rest of `buf` may
    still be arriving. offset : return (array, the data's offset in `buf`).
    """
    head = io.BytesIO(bytes(memoryview(buf)[:NPY_HEADER_BYTES]))
    try:
        major, _ = np.lib.format.read_magic(head)
        if major == 1:
            shape, fortran, dtype = np.lib.format.read_array_header_1_0(head)
        elif major in (2, 3):
            shape, fortran, dtype = np.lib.format.read_array_header_2_0(head)
        else:
            raise ValueError(f"unsupported .npy version {major}")
    except Exception as exc:
        raise npy_problem(field) from exc
    if not all(isinstance(d, int) and d >= 0 for d in shape):  # numpy's reader lets -1 by
        raise Problem(422, f"{field}: an .npy shape of negative lengths {shape}", field=field)
    if structured and dtype.names is not None:
        _check_fields(dtype)
    elif dtype.hasobject or dtype.kind not in "fiu":
        raise Problem(422, f"{field}: expected a numeric .npy array", field=field)
    start = head.tell()
    count = math.prod(shape)
    if len(buf) - start != count * dtype.itemsize:
        raise Problem(
            422,
            f"{field}: .npy data is {len(buf) - start} bytes, its header says "
            f"{count * dtype.itemsize} ({shape} {dtype})",
            field=field,
        )
    # through a memoryview, so that the array's base (and a structured array's fields'
    # base) is this array and not the buffer's own (`arrays.records_within` reads it)
    flat = np.frombuffer(memoryview(buf), dtype=dtype, count=count, offset=start)
    arr = flat.reshape(shape, order="F" if fortran else "C")
    return (arr, start) if offset else arr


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


class ArrivingPoints:
    """A raw `.npy` points body whose rows are used as they arrive: `arr` is a view of the
    whole body's buffer, of which the rows `arrive` waited for are in (rows past them are
    not yet written). C-ordered rows arrive one after another, so the points of a long
    body can be evaluated part by part while the rest of it is still on the wire."""

    def __init__(self, body: BodyBuffer, arr: np.ndarray, offset: int):
        self.body = body
        self.arr = arr
        self.fields = point_fields(arr)  # (points, normals, footprint): views, checked
        self.n = arr.shape[0]
        self._offset = offset
        self._row_bytes = arr.dtype.itemsize * math.prod(arr.shape[1:])

    async def arrive(self, stop: int) -> None:
        """Read the body until its first `stop` rows are in (to its end for the last)."""
        if stop >= self.n:
            await self.body.finish()
        else:
            await self.body.fill(self._offset + stop * self._row_bytes)


def arrives_in_parts(arr: np.ndarray, part_points: int) -> bool:
    """Whether an .npy body's array is worth evaluating as it arrives: rows in C order,
    more than one part of `part_points` rows (0: never)."""
    return 0 < part_points < (arr.shape[0] if arr.ndim else 0) and (
        arr.ndim == 1 or arr.flags.c_contiguous
    )


async def read_points_npy(
    request: Request, max_points: int, timings: dict, part_points: int = 0, buffers=None
):
    """(PointsParams, points, normals, footprint) from an application/x-npy request: the
    points alone, or a structured array of them and their normals and footprints.

    part_points : a body of more than this many C-ordered rows (and a Content-Length) is
    not read to its end here: `points` is then an `ArrivingPoints` (normals and footprint
    None), whose array's rows the caller evaluates as they arrive. Its header is read and
    checked first either way, its count too (413 before the rest is read). buffers : the
    `BodyBuffers` a body with a Content-Length is read into (None: a buffer of its own).
    """
    raw = request.query_params.get("params")
    params = (
        PointsParams()
        if raw is None
        else validate(PointsParams, parse_json(raw, "params"), "params")
    )
    start = time.perf_counter()
    length = announced_length(request)
    if length is None:  # chunked: no buffer to fill in place, the whole body first
        buf = await read_body(request, array=True)
        body, read = None, time.perf_counter()
    else:
        body = BodyBuffer(request, length, array=True, buffers=buffers)
        await body.fill(NPY_HEADER_BYTES)  # the header's bytes, or the whole of a short body
        buf, read = body.buf, time.perf_counter()
    arr, offset = npy_view(buf, "points", structured=True, offset=True)
    if arr.ndim:
        check_count(arr.shape[0], max_points, "points", "points")
    parsed = time.perf_counter() - read
    if body is not None and arrives_in_parts(arr, part_points):
        arriving = ArrivingPoints(body, arr, offset)  # its fields checked before the rest
        timings["parse"] = parsed
        return params, arriving, None, None
    if body is not None:
        await body.finish()
    timings["upload"], timings["parse"] = time.perf_counter() - start - parsed, parsed
    return (params, *point_fields(arr))


async def read_points_multipart(
    request: Request, max_points: int, max_json_bytes: int, timings: dict
):
    """(PointsParams, points, normals, footprint) from a multipart request of `params` JSON
    and `.npy` parts, every array a view of the body read once (`split_multipart`)."""
    start = time.perf_counter()
    body = await read_body(request)
    timings["upload"] = time.perf_counter() - start

    def parse():  # passes over the whole body: not on the event loop
        parts = split_multipart(body, request.headers.get("content-type", ""), 7)
        params = params_part(parts, PointsParams, max_json_bytes)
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

    return await _timed_parse(parse, timings)


async def _timed_parse(parse, timings: dict):
    """parse() in a thread (it passes over the whole body), its seconds as `parse`."""
    start = time.perf_counter()
    out = await asyncio.to_thread(parse)
    timings["parse"] = time.perf_counter() - start
    return out


async def read_points(
    request: Request,
    *,
    max_points: int,
    max_json_bytes: int,
    timings: dict,
    part_points: int = 0,
    buffers=None,
):
    """(PointsParams, points, normals, footprint) from a JSON, multipart or .npy request.

    timings : gets the seconds of its stages, `upload` (the body read) and `parse` (the
    body made into arrays), for `X-Gabortex-Timings`. part_points, buffers : a long .npy
    body's points arrive as an `ArrivingPoints`, in a kept buffer (`read_points_npy`).
    """
    ctype = request.headers.get("content-type", "")
    if ctype.startswith("application/json"):
        start = time.perf_counter()
        raw = await request.body()
        timings["upload"] = time.perf_counter() - start

        def parse():  # a big JSON body takes a while to parse: not on the event loop
            req = validate(PointsRequest, parse_json(raw, "body"))
            check_count(len(req.points), max_points, "points", "points")
            points = as_array(req.points, "points")
            normals = None if req.normals is None else as_array(req.normals, "normals")
            footprint = None if req.footprint is None else as_array(req.footprint, "footprint")
            params = PointsParams(noise=req.noise, mode=req.mode, output=req.output)
            return params, points, normals, footprint

        return await _timed_parse(parse, timings)
    if ctype.startswith("application/x-npy"):  # one raw .npy array
        return await read_points_npy(request, max_points, timings, part_points, buffers)
    if ctype.startswith("multipart/form-data"):  # parsed in memory
        return await read_points_multipart(request, max_points, max_json_bytes, timings)
    raise unsupported_type(ctype, "use application/json, multipart/form-data or application/x-npy")

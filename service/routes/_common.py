"""Helpers shared by the routers: parsing JSON parts, array checks, value responses."""

from __future__ import annotations

import asyncio
import json

import numpy as np
from fastapi import Request
from fastapi.responses import Response, StreamingResponse
from pydantic import BaseModel
from starlette.datastructures import UploadFile

from .. import formats
from ..problems import Problem

_SCHEMAS: dict[str, type[BaseModel]] = {}


def schema_ref(model: type[BaseModel]) -> dict:
    """A reference to `model` under components/schemas, for hand-written request bodies.

    The routes read their bodies themselves (JSON or multipart), so FastAPI does not see
    these models; `component_schemas` hands them to the OpenAPI document.
    """
    _SCHEMAS[model.__name__] = model
    return {"$ref": f"#/components/schemas/{model.__name__}"}


def component_schemas() -> dict:
    """The models behind `schema_ref`, with their nested models, as OpenAPI components."""
    out = {}
    for name, model in _SCHEMAS.items():
        schema = model.model_json_schema(ref_template="#/components/schemas/{model}")
        out.update(schema.pop("$defs", {}))
        out[name] = schema
    return out


def state(request: Request):
    """The app's shared state: settings, scheduler, device, metrics."""
    return request.app.state


def parse_json(raw: bytes | str, field: str):
    """JSON text -> Python value, 422 naming `field` when malformed."""
    try:
        return json.loads(raw)
    except (ValueError, UnicodeDecodeError) as exc:
        raise Problem(422, f"{field}: not valid JSON ({exc})", field=field) from exc


def validate(model: type[BaseModel], data, field: str = "body"):
    """model.model_validate(data); pydantic errors reach the problem handler with paths."""
    if not isinstance(data, dict):
        raise Problem(422, f"{field}: expected a JSON object", field=field)
    return model.model_validate(data)


def check_format(data, allowed) -> None:
    """An unknown output `format` is a 415 (unsupported media type), before validation."""
    fmt = data.get("format") if isinstance(data, dict) else None
    if isinstance(fmt, str) and fmt not in allowed:
        raise Problem(
            415, f"format: unsupported {fmt!r}; use one of {', '.join(allowed)}", field="format"
        )


async def json_body(request: Request):
    ctype = request.headers.get("content-type", "")
    if not ctype.startswith("application/json"):
        raise Problem(
            415,
            f"content-type: expected application/json, got {ctype or '(none)'!r}",
            field="content-type",
        )
    return parse_json(await request.body(), "body")


def as_array(value, field: str, dtype=np.float64) -> np.ndarray:
    """Nested lists (or an array) as a numeric array; ragged input is a 422."""
    try:
        arr = np.asarray(value, dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise Problem(422, f"{field}: not a rectangular numeric array", field=field) from exc
    return arr


def check_array(arr: np.ndarray, field: str, tail: tuple[int, ...], n: int | None) -> None:
    """Shape (n, *tail) and finite values, else 422 naming `field`."""
    if arr.ndim != 1 + len(tail) or arr.shape[1:] != tail:
        want = "(N, " + ", ".join(map(str, tail)) + ")"
        raise Problem(422, f"{field}: expected shape {want}, got {arr.shape}", field=field)
    if n is not None and arr.shape[0] != n:
        raise Problem(
            422, f"{field}: expected {n} rows to match points, got {arr.shape[0]}", field=field
        )
    if arr.dtype.kind == "f" and not np.isfinite(arr).all():
        raise Problem(422, f"{field}: contains NaN or infinite values", field=field)


def check_count(n: int, limit: int, field: str, what: str) -> None:
    if n > limit:
        raise Problem(413, f"{field}: {n} {what}, more than the limit of {limit}", field=field)


async def values_response(values: np.ndarray, accept: str | None) -> Response:
    """(N,) float32 as .npy when Accept asks for it, else JSON {"values": [...]}.

    The .npy body streams the header and then views of the array: no copy of the values.
    """
    if formats.wants(accept, formats.NPY):
        header, parts = formats.npy_parts(values)
        length = len(header) + values.nbytes

        async def body():
            yield header
            for part in parts:
                yield part

        return StreamingResponse(
            body(), media_type=formats.NPY, headers={"content-length": str(length)}
        )
    # encoding millions of floats as JSON takes a while: not on the event loop
    body = await asyncio.to_thread(lambda: json.dumps({"values": values.tolist()}).encode())
    return Response(body, media_type="application/json")


async def mesh_upload(request: Request, model: type[BaseModel], allowed_outputs=None):
    """(params, mesh format, mesh bytes) from a multipart `mesh` + `params` request.

    The mesh format is the form's `format` field, else the file extension, allowlisted
    (415); `params` is `model` as JSON (defaults when left out). An output `format` inside
    params outside `allowed_outputs` is a 415 too, before validation.
    """
    ctype = request.headers.get("content-type", "")
    if not ctype.startswith("multipart/form-data"):
        raise Problem(
            415,
            f"content-type: use multipart/form-data, got {ctype or '(none)'!r}",
            field="content-type",
        )
    form = await request.form(max_files=2, max_fields=4)
    try:
        part = form.get("mesh")
        if not isinstance(part, UploadFile):
            raise Problem(422, "mesh: missing (a file part)", field="mesh")
        override = form.get("format")
        fmt = formats.mesh_format(part.filename, override if isinstance(override, str) else None)
        raw = form.get("params")
        if isinstance(raw, UploadFile):
            raw = await raw.read()
        if raw is None:
            params = model()
        else:
            data = parse_json(raw, "params")
            if allowed_outputs is not None:
                check_format(data, allowed_outputs)
            params = validate(model, data, "params")
        data = await part.read()
    finally:
        await form.close()
    return params, fmt, data

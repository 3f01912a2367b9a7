"""JSON bodies and parts: parsed (422 naming the field when malformed), size-checked
(the one 413 of a JSON part), validated against a schema."""

from __future__ import annotations

import asyncio
import json

from fastapi import Request
from pydantic import BaseModel

from service.problems import Problem


def parse_json(raw: bytes | str, field: str):
    """JSON text -> Python value, 422 naming `field` when malformed."""
    try:
        return json.loads(raw)
    except json.JSONDecodeError as exc:  # where, in our words
        where = f"{exc.msg.lower()} at line {exc.lineno} column {exc.colno}"
        raise Problem(422, f"{field}: not valid JSON ({where})", field=field) from exc
    except (ValueError, UnicodeDecodeError) as exc:
        raise Problem(422, f"{field}: not valid JSON (not UTF-8 text)", field=field) from exc
    except RecursionError as exc:
        raise Problem(422, f"{field}: JSON nested too deeply", field=field) from exc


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


def unsupported_type(ctype: str, wanted: str) -> Problem:
    """The 415 of a body whose content type is not one the route reads (`wanted` says
    which, as an instruction: "use multipart/form-data")."""
    return Problem(415, f"content-type: {wanted}, got {ctype or '(none)'!r}", field="content-type")


async def read_json(request: Request):
    """The request's JSON body as Python values (415 unless the content type is JSON)."""
    ctype = request.headers.get("content-type", "")
    if not ctype.startswith("application/json"):
        raise unsupported_type(ctype, "expected application/json")
    raw = await request.body()
    return await asyncio.to_thread(parse_json, raw, "body")


def sized_json(raw, field: str, max_bytes: int):
    """JSON text of at most `max_bytes` (413 naming `field` beyond) as Python values."""
    if len(raw) > max_bytes:
        raise Problem(413, f"{field}: {len(raw)} bytes of JSON, more than {max_bytes}", field=field)
    return parse_json(bytes(raw), field)


def params_of(data, model: type[BaseModel], field: str, allowed_outputs=None):
    """Parsed JSON as `model`; an output `format` outside `allowed_outputs` is a 415
    before validation."""
    if allowed_outputs is not None:
        check_format(data, allowed_outputs)
    return validate(model, data, field)


def params_part(parts: dict, model: type[BaseModel], max_bytes: int, allowed_outputs=None):
    """The `params` JSON part of a multipart body as `model` (its defaults when there is
    none): 413 above `max_bytes`, then parsed and validated as a JSON body is; an output
    `format` outside `allowed_outputs` is a 415 before validation."""
    if "params" not in parts:
        return model()
    data = sized_json(parts["params"][1], "params", max_bytes)
    return params_of(data, model, "params", allowed_outputs)

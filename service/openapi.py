"""The OpenAPI document's shared pieces: component schemas, request bodies, responses.

The routes read their bodies themselves (JSON or multipart, decoded in `decoding`), so
FastAPI does not see their models; the bodies are written here once and referenced by
every route that takes them (one multipart mesh body for noise, render and bake).
"""

from __future__ import annotations

from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi
from pydantic import BaseModel

from .decoding import MESH_FORMATS
from .encoding import NPY
from .schemas import JobStatus, PointsRequest, ValuesResponse

_SCHEMAS: dict[str, type[BaseModel]] = {}
BINARY = {"schema": {"type": "string", "format": "binary"}}


def schema_ref(model: type[BaseModel]) -> dict:
    """A reference to `model` under components/schemas, for hand-written request bodies;
    `component_schemas` hands the model to the document."""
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


def binary(media_types) -> dict:
    """A response `content` of raw bytes in each of `media_types`."""
    return {t: BINARY for t in media_types}


def json_body(model: type[BaseModel]) -> dict:
    """The `openapi_extra` of a route whose body is `model` as JSON."""
    return {
        "requestBody": {
            "required": True,
            "content": {"application/json": {"schema": schema_ref(model)}},
        }
    }


def mesh_body(params_model: type[BaseModel]) -> dict:
    """The multipart body of every mesh route: the `mesh` file, `params` as JSON, `format`."""
    what = params_model.__name__
    return {
        "requestBody": {
            "required": True,
            "content": {
                "multipart/form-data": {
                    "schema": {
                        "type": "object",
                        "properties": {
                            "mesh": {
                                "type": "string",
                                "format": "binary",
                                "description": "OBJ, PLY, STL, OFF or GLB.",
                            },
                            "params": {
                                **schema_ref(params_model),
                                "description": f"{what} as JSON.",
                            },
                            "format": {
                                "type": "string",
                                "enum": list(MESH_FORMATS),
                                "description": "The mesh's format; overrides the extension.",
                            },
                        },
                        "required": ["mesh"],
                    },
                    "encoding": {"params": {"contentType": "application/json"}},
                }
            },
        }
    }


def points_body() -> dict:
    """The body of `POST /v1/noise/points`: JSON lists, or multipart with .npy parts."""
    npy_part = {"type": "string", "format": "binary", "description": ".npy"}
    fields = {
        "params": {"type": "string", "description": "PointsParams as JSON."},
        "points": npy_part,
        "normals": npy_part,
        "footprint": npy_part,
    }
    return {
        "requestBody": {
            "required": True,
            "content": {
                "application/json": {"schema": schema_ref(PointsRequest)},
                "multipart/form-data": {
                    "schema": {
                        "type": "object",
                        "properties": fields,
                        "required": ["params", "points"],
                    }
                },
            },
        }
    }


def values_content() -> dict:
    """Values, one per point: JSON `ValuesResponse`, or .npy float32."""
    return {"application/json": {"schema": schema_ref(ValuesResponse)}, NPY: BINARY}


def job_response() -> dict:
    """The 202 of a render or bake started as a job."""
    return {
        "description": "Accepted as a job (above the size threshold, or `async`): the "
        "JobStatus; `Location` is /v1/jobs/{id}.",
        "content": {"application/json": {"schema": schema_ref(JobStatus)}},
    }


def install(app: FastAPI) -> None:
    """Make `app.openapi()` the generated document plus the hand-referenced components."""

    def openapi() -> dict:
        if app.openapi_schema is None:
            schema = get_openapi(
                title=app.title,
                version=app.version,
                summary=app.summary,
                description=app.description,
                routes=app.routes,
            )
            components = schema.setdefault("components", {}).setdefault("schemas", {})
            for name, body in component_schemas().items():
                components.setdefault(name, body)
            app.openapi_schema = schema
        return app.openapi_schema

    app.openapi = openapi

"""The OpenAPI document's shared pieces: component schemas, request bodies, responses.

The routes read their bodies themselves (JSON or multipart, decoded in `service.bodies`), so
FastAPI does not see their models; the bodies are written here once and referenced by
every route that takes them (one multipart mesh body for noise, render and bake).
"""

from __future__ import annotations

from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi
from pydantic import BaseModel

from service import meshio
from service.answers.encoding import NPY
from service.bodies.meshes import MESH_FORMATS
from service.jobs.runner import TIMINGS_HEADER
from service.problems import PROBLEM_JSON
from service.schemas import JobStatus, PointsParams, PointsRequest, Problem, ValuesResponse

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
    """The multipart body of every mesh route: the `mesh` file, `params` as JSON, `format`;
    where the parameters can name a stored mesh (`mesh_id`), also the parameters alone
    as a JSON body, and the `mesh` part is left out with a `mesh_id`."""
    what = params_model.__name__
    stored = "mesh_id" in params_model.model_fields
    json_alone = {"application/json": {"schema": schema_ref(params_model)}} if stored else {}
    return {
        "requestBody": {
            "required": True,
            "content": {
                **json_alone,
                "multipart/form-data": {
                    "schema": {
                        "type": "object",
                        "properties": {
                            "mesh": {
                                "type": "string",
                                "format": "binary",
                                "description": "OBJ, PLY, STL, OFF, GLB or glTF"
                                + (" (or `mesh_id` in params)." if stored else "."),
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
                        **({} if stored else {"required": ["mesh"]}),
                        "additionalProperties": False,
                    },
                    "encoding": {"params": {"contentType": "application/json"}},
                },
            },
        }
    }


def points_body() -> dict:
    """The body of `POST /v1/noise/points`: JSON lists, multipart with .npy parts, or one
    raw .npy of the points or of structured records (its parameters in the query)."""
    npy_part = {"type": "string", "format": "binary", "description": ".npy"}
    fields = {
        "params": {**schema_ref(PointsParams), "description": "PointsParams as JSON."},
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
                        "required": ["points"],
                        "additionalProperties": False,
                    },
                    "encoding": {"params": {"contentType": "application/json"}},
                },
                NPY: {
                    "schema": {
                        "type": "string",
                        "format": "binary",
                        "description": "One .npy file: the points, (N, 3) or (N, 2) "
                        "planar, or a structured (N,) array with the fields `points` "
                        "(3,) or (2,), optionally `normals` (3,) and `footprint` (3, 2) "
                        "or (2, 2) (e.g. numpy dtype [('points', '<f4', (3,)), "
                        "('footprint', '<f4', (3, 2))]); the PointsParams JSON in the "
                        "`params` query parameter.",
                    }
                },
            },
        },
        "parameters": [
            {
                "name": "params",
                "in": "query",
                "required": False,
                "description": "PointsParams as JSON, for an application/x-npy body only "
                "(JSON and multipart bodies carry their own).",
                "schema": {"type": "string"},
            }
        ],
    }


def values_content() -> dict:
    """Values, one per point: JSON `ValuesResponse`, or .npy float32."""
    return {"application/json": {"schema": schema_ref(ValuesResponse)}, NPY: BINARY}


def job_response() -> dict:
    """The 202 of a render or bake started as a job."""
    return {
        "description": "Accepted as a job (above a size threshold, long estimated work, "
        "or `async`): the JobStatus; `Location` is /v1/jobs/{id}.",
        "content": {"application/json": {"schema": schema_ref(JobStatus)}},
    }


def mesh_work_responses(description: str, media_types, headers: dict | None = None) -> dict:
    """The answers of a render or bake of an uploaded mesh: 200 the file in one of
    `media_types` (with the stage timings, the mesh changes and `headers`), or 202 a job."""
    return {
        200: {
            "description": description,
            "content": binary(media_types),
            "headers": {
                TIMINGS_HEADER: {"schema": {"type": "string"}},
                meshio.CHANGES_HEADER: meshio.CHANGES_DOC,
                **(headers or {}),
            },
        },
        202: job_response(),
    }


def mesh_route(model: type[BaseModel], answer: str, media_types, headers=None) -> dict:
    """`router.post` keywords of a render or bake route: `model`'s docstring as the
    description, its answers (`mesh_work_responses`) and its multipart body (`mesh_body`)."""
    return {
        "description": model.__doc__,
        "responses": mesh_work_responses(answer, media_types, headers),
        "openapi_extra": mesh_body(model),
    }


# the problem+json answers each kind of operation can give, beside its own
PROBLEMS = {
    400: "A malformed request (multipart form, HTTP), a Host this server does not answer "
    "to, or more than one Authorization header.",
    401: "No API key, or not one this server knows (when it has keys).",
    403: "A request from a web page on another origin (Origin, Sec-Fetch-Site) that "
    "GABORTEX_ALLOWED_ORIGINS does not list.",
    404: "No such job or stored mesh (fetched, expired, cancelled or deleted, another "
    "key's, or never created).",
    405: "The path does not answer this method; `Allow` lists those it does.",
    406: "An Accept the answer cannot take (usda: of a bake, or of a mesh too large for text).",
    408: "The request's headers or body arrived too slowly.",
    409: "The job has not finished yet.",
    410: "The job's result expired.",
    413: "Too large for this server's limits: body (on any method), counts, pixels, or "
    "estimated work.",
    415: "An unsupported content type, mesh or output format.",
    416: "The range lies outside the result.",
    422: "Invalid input; `errors[].field` names it.",
    429: "The queue, the job store, this key's share or its rate is spent; see Retry-After.",
    503: "The time limit ran out, the kernels are not ready, or the connections are all taken.",
}


def _problems(codes) -> dict:
    out = {}
    for code in codes:
        response = {
            "description": PROBLEMS[code],
            "content": {PROBLEM_JSON: {"schema": schema_ref(Problem)}},
        }
        if code == 429:
            response["headers"] = {"Retry-After": {"schema": {"type": "integer"}}}
        if code == 405:
            response["headers"] = {"Allow": {"schema": {"type": "string"}}}
        if code == 416:
            response["headers"] = {"Content-Range": {"schema": {"type": "string"}}}
        out[str(code)] = response
    return out


def _document_problems(schema: dict) -> None:
    """Every operation lists the problem+json answers it can give (FastAPI's own 422
    schema, which this service never sends, is replaced)."""
    for path, item in schema.get("paths", {}).items():
        for method, op in item.items():
            # any request: a bad Host or Authorization, another site's page, a body over
            # the limits (whatever the method), beyond the connection cap
            codes = {400, 403, 413, 503}
            if path.startswith("/v1/"):
                codes |= {401, 429}  # a key's rate
            if method == "post":
                codes |= {400, 408, 413, 415, 422, 429, 503}
            if path.startswith("/v1/meshes/"):
                codes |= {404}
            if path.startswith("/v1/jobs/"):
                codes |= {404}
                if path.endswith("/result"):
                    codes |= {409, 410, 416}
            if path in ("/v1/bake", "/v1/noise/mesh"):
                codes |= {406}
            if path == "/metrics":
                codes |= {401}
            if path == "/readyz":
                codes |= {503}
            responses = op.setdefault("responses", {})
            if "HTTPValidationError" in str(responses.get("422")):
                del responses["422"]  # FastAPI's; this service's 422s are problem+json
            for code, response in _problems(sorted(codes)).items():
                own = responses.get(code, {}).get("description")  # the route's own words
                responses[code] = {**response, "description": own or response["description"]}
            if path.endswith("/result"):
                # a failed job's result is its own error, whatever its status
                responses["default"] = {
                    "description": "The failed job's error.",
                    "content": {PROBLEM_JSON: {"schema": schema_ref(Problem)}},
                }
    components = schema.get("components", {}).get("schemas", {})
    for name in ("HTTPValidationError", "ValidationError"):
        components.pop(name, None)
    # a method no operation of a path names: not an operation's answer, so one shared
    # response (HEAD is answered wherever GET is)
    schema.setdefault("components", {}).setdefault("responses", {}).update(
        {"MethodNotAllowed": _problems([405])["405"]}
    )


def install(app: FastAPI) -> None:
    """Make `app.openapi()` the generated document plus the hand-referenced components,
    with every operation's problem responses."""

    def openapi() -> dict:
        if app.openapi_schema is None:
            schema = get_openapi(
                title=app.title,
                version=app.version,
                summary=app.summary,
                description=app.description,
                routes=app.routes,
            )
            _document_problems(schema)
            components = schema.setdefault("components", {}).setdefault("schemas", {})
            # the models' own schemas, also where a response model (JobStatus) put its
            # serialization form (which leaves out the defaults) first
            components.update(component_schemas())
            app.openapi_schema = schema
        return app.openapi_schema

    app.openapi = openapi

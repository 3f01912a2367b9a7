"""Stored meshes: the upload's parameters and the record a client reads back."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class MeshUploadParams(BaseModel):
    """The JSON part (`params`) of `POST /v1/meshes`; left out, the server's defaults."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True)

    ttl_s: float | None = Field(
        None,
        gt=0.0,
        description="Seconds the mesh lives after its upload and after each use; left "
        "out: the server's mesh_ttl_s (up to its mesh_max_ttl_s).",
    )


class MeshRecord(BaseModel):
    """A stored mesh: what its upload was and what its decoding found. `faces` counts
    triangles after triangulation (0 for a point cloud), `up` the file format's up axis;
    `created` and `expires` are Unix seconds, `expires` moving `ttl_s` on at each use."""

    model_config = ConfigDict(frozen=True)

    id: str
    format: str
    size: int = Field(description="Bytes of the file.")
    vertices: int
    faces: int
    objects: int
    has_uvs: bool
    up: str
    created: float
    expires: float
    ttl_s: float


class MeshInfo(MeshRecord):
    """A stored mesh's record as a client reads it, with its URL."""

    url: str


class MeshList(BaseModel):
    """The key's stored meshes, the oldest first."""

    meshes: list[MeshInfo]

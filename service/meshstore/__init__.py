"""Stored meshes: a file uploaded once (`POST /v1/meshes`) and named by id in renders,
bakes and mesh evaluations, so that a tool orbiting one mesh sends it once, not with
every frame.

`MeshStore` keeps each file's bytes and what its decoding found, for one key (another
key's id is unknown to it), until `ttl_s` after its upload or last use; it holds each
key's share (`key_meshes` files, `key_mesh_bytes` bytes) and the server's
(`max_mesh_bytes`). `memory.MemoryMeshStore` keeps them in this process,
`redis_store.RedisMeshStore` in the job store's Redis, shared by every replica. The
decoded, checked mesh on the device is a per-process cache (`decoded.DecodedMeshes`):
files are immutable under their id, so a replica that has one decoded never asks Redis
for the bytes again.
"""

from __future__ import annotations

import abc
import math

from service.jobs.runner import new_id
from service.problems import Problem
from service.schemas.meshes import MeshInfo, MeshRecord


class StoredMesh(MeshRecord):
    """A stored mesh's record (`schemas.MeshRecord`) and the key that owns it."""

    owner: str

    def answer(self) -> dict:
        """The JSON a client reads (`schemas.MeshInfo`): the owner left out, the URL in."""
        out = self.model_dump(exclude={"owner"})
        return MeshInfo(**out, url=f"/v1/meshes/{self.id}").model_dump()


def no_such_mesh(mesh_id: str, field: str | None = None) -> Problem:
    """The one answer for an id this key cannot use: never uploaded, expired, deleted, or
    another key's (so that an id tells nobody else anything). As a route's path: 404; as a
    request's `mesh_id` field: 422 naming it."""
    shown = mesh_id[:64]
    detail = f"no stored mesh {shown!r} for this key (never uploaded, expired or deleted)"
    if field is None:
        return Problem(404, detail, kind="not-found")
    return Problem(422, f"{field}: {detail}; upload it again (POST /v1/meshes)", field=field)


class MeshStore(abc.ABC):
    """The stored meshes of every key; subclasses keep the records and the bytes.

    ttl_s : each mesh's life after its upload or last use, unless its upload asks for
    another (up to max_ttl_s); key_meshes, key_bytes : one key's share; max_bytes : the
    server's bytes in all; clock : wall seconds (tests move it).
    """

    def __init__(
        self,
        ttl_s: float,
        max_ttl_s: float,
        key_meshes: int,
        key_bytes: int,
        max_bytes: int,
        clock,
    ):
        self.ttl_s = ttl_s
        self.max_ttl_s = max_ttl_s
        self.key_meshes = key_meshes
        self.key_bytes = key_bytes
        self.max_bytes = max_bytes
        self.clock = clock

    def check_upload(self, size: int, ttl_s: float | None) -> float:
        """The mesh's ttl_s; a file larger than a key's whole share is a 413 (waiting
        would not help), a ttl_s beyond max_ttl_s a 422."""
        if size > self.key_bytes:
            raise Problem(
                413,
                f"mesh: {size} bytes, more than the {self.key_bytes} bytes of stored "
                "meshes a key may hold",
                field="mesh",
            )
        if ttl_s is None:
            return self.ttl_s
        if ttl_s > self.max_ttl_s:
            raise Problem(422, f"ttl_s: at most {self.max_ttl_s:g} s on this server", field="ttl_s")
        return ttl_s

    async def check_room(self, owner: str, size: int) -> None:
        """429 (`refused`) when the key's share has no room for a file of `size` bytes
        now: asked before an upload is decoded, so that a key at its share costs no
        decoding (`put` decides again, atomically, after it)."""
        self.check_share(await self.list(owner), size)

    def check_share(self, mine: list[StoredMesh], size: int) -> None:
        """429 (`refused`) when a key holding `mine` (its live meshes) has no room for a
        file of `size` bytes: its count or its bytes; Retry-After when its first expires."""
        first_free = min((s.expires for s in mine), default=None)
        wait_s = None if first_free is None else first_free - self.clock()
        if len(mine) >= self.key_meshes:
            raise self.refused("key-meshes", wait_s)
        if sum(s.size for s in mine) + size > self.key_bytes:
            raise self.refused("key-bytes", wait_s)

    def record(self, owner: str, size: int, found: dict, ttl_s: float) -> StoredMesh:
        """A new mesh's record under a new id, its life starting now."""
        now = self.clock()
        return StoredMesh(
            id=new_id(),
            owner=owner,
            size=size,
            created=now,
            expires=now + ttl_s,
            ttl_s=ttl_s,
            **found,
        )

    def refused(self, what: str, wait_s: float | None) -> Problem:
        """429 for a share that is full: `what` "key-meshes", "key-bytes" or "bytes",
        Retry-After the seconds until the first mesh that frees room expires."""
        detail = {
            "key-meshes": f"this key holds {self.key_meshes} stored meshes, its share",
            "key-bytes": f"this key's stored meshes hold its share of {self.key_bytes} bytes",
            "bytes": "the server's mesh storage is full",
        }[what]
        retry = max(1, math.ceil(wait_s)) if wait_s is not None else max(1, round(self.ttl_s))
        return Problem(
            429,
            f"{detail}; delete one (DELETE /v1/meshes/{{id}}) or retry after {retry} s",
            kind="meshes-full",
            headers={"Retry-After": str(retry)},
        )

    @abc.abstractmethod
    async def put(self, owner: str, data: bytes, found: dict, ttl_s: float) -> StoredMesh:
        """Store `data` for `owner` (`found`: format, vertices, faces, objects, has_uvs,
        up); 429 (`refused`) when a share is full."""

    @abc.abstractmethod
    async def get(self, owner: str, mesh_id: str, touch: bool = False) -> StoredMesh | None:
        """`owner`'s mesh `mesh_id`, or None; `touch`: its life starts again (a use)."""

    @abc.abstractmethod
    async def data(self, owner: str, mesh_id: str) -> bytes | None:
        """The file's bytes, or None when it is gone."""

    @abc.abstractmethod
    async def delete(self, owner: str, mesh_id: str) -> bool:
        """Remove `owner`'s mesh; False when there was none."""

    @abc.abstractmethod
    async def list(self, owner: str) -> list[StoredMesh]:
        """`owner`'s meshes, the oldest first."""

    async def use(self, owner: str, mesh_id: str, field: str = "mesh_id") -> StoredMesh:
        """The mesh a request names in `field`, its life renewed; 422 naming the field when
        this key has none of that id."""
        stored = await self.get(owner, mesh_id, touch=True)
        if stored is None:
            raise no_such_mesh(mesh_id, field)
        return stored


def make_mesh_store(settings, jobs) -> MeshStore:
    """Meshes beside the jobs: in this process with the memory job store, in its Redis
    (the same connection and key prefix) with a Redis job store."""
    common = {
        "ttl_s": settings.mesh_ttl_s,
        "max_ttl_s": settings.mesh_max_ttl_s,
        "key_meshes": settings.key_meshes,
        "key_bytes": settings.key_mesh_bytes_for(),
        "max_bytes": settings.max_mesh_bytes,
    }
    if settings.job_store == "memory":
        from service.meshstore.memory import MemoryMeshStore

        return MemoryMeshStore(**common)
    from service.meshstore.redis_store import RedisMeshStore

    return RedisMeshStore(jobs.redis, prefix=settings.job_store_prefix, **common)

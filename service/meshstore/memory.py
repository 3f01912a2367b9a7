"""Stored meshes of this process, in its memory (the memory job store's companion).
Every method runs on the event loop, so none needs a lock."""

from __future__ import annotations

import time

from service.meshstore import MeshStore, StoredMesh


class MemoryMeshStore(MeshStore):
    """Meshes by id with their bytes; expired ones are dropped whenever the store is used."""

    def __init__(self, *, clock=time.time, **limits):
        super().__init__(clock=clock, **limits)
        self._meshes: dict[str, tuple[StoredMesh, bytes]] = {}

    def _sweep(self) -> None:
        now = self.clock()
        for mesh_id, (stored, _) in list(self._meshes.items()):
            if now >= stored.expires:
                del self._meshes[mesh_id]

    def _of(self, owner: str) -> list[StoredMesh]:
        return [s for s, _ in self._meshes.values() if s.owner == owner]

    def held_bytes(self) -> int:
        return sum(s.size for s, _ in self._meshes.values())

    async def put(self, owner: str, data: bytes, found: dict, ttl_s: float) -> StoredMesh:
        self._sweep()
        self.check_share(self._of(owner), len(data))
        if self.held_bytes() + len(data) > self.max_bytes:
            soonest = min((s.expires for s, _ in self._meshes.values()), default=None)
            raise self.refused("bytes", soonest - self.clock() if soonest else None)
        stored = self.record(owner, len(data), found, ttl_s)
        self._meshes[stored.id] = (stored, bytes(data))
        return stored

    async def get(self, owner: str, mesh_id: str, touch: bool = False) -> StoredMesh | None:
        self._sweep()
        held = self._meshes.get(mesh_id)
        if held is None or held[0].owner != owner:
            return None
        stored, data = held
        if touch:
            stored = stored.model_copy(update={"expires": self.clock() + stored.ttl_s})
            self._meshes[mesh_id] = (stored, data)
        return stored

    async def data(self, owner: str, mesh_id: str) -> bytes | None:
        held = self._meshes.get(mesh_id)
        return held[1] if held is not None and held[0].owner == owner else None

    async def delete(self, owner: str, mesh_id: str) -> bool:
        if await self.get(owner, mesh_id) is None:
            return False
        del self._meshes[mesh_id]
        return True

    async def list(self, owner: str) -> list[StoredMesh]:
        self._sweep()
        return sorted(self._of(owner), key=lambda s: s.created)

"""Stored meshes in the job store's Redis: every replica that names the same URL and prefix
sees the same meshes and holds each key to one share.

Keys (after the prefix): `mesh:<id>` a hash of the record, `mesh:<id>:data` the file,
both expiring with the mesh (Redis drops them itself); `owner:<owner>:meshes` and
`meshes` sorted sets of ids scored by their expiry in ms, `mesh-sizes` a hash of id ->
bytes, `mesh-bytes` the sum of the live sizes. The bookkeeping is swept by score inside
each script, so admission, renewal and deletion are atomic across replicas.
"""

from __future__ import annotations

import time

from service.jobs.redis_store import call_redis
from service.meshstore import MeshStore, StoredMesh

# the ids past their expiry leave the sets, the sizes and the byte count (KEYS: owner set,
# all set, sizes hash, byte count; ARGV[1]: now in ms). Shared by the scripts below.
_SWEEP = """
local function sweep(owner_set, all_set, sizes, total, now)
  local gone = redis.call('ZRANGEBYSCORE', all_set, '-inf', now)
  for _, id in ipairs(gone) do
    local size = tonumber(redis.call('HGET', sizes, id) or '0')
    redis.call('HDEL', sizes, id)
    redis.call('DECRBY', total, size)
  end
  redis.call('ZREMRANGEBYSCORE', all_set, '-inf', now)
  redis.call('ZREMRANGEBYSCORE', owner_set, '-inf', now)
end
"""

# KEYS: owner set, all set, sizes, byte count, record; ARGV: now, expiry (ms), id, size,
# key meshes, key bytes, max bytes, ttl (ms), the record as JSON. Returns {0, ""} when
# admitted, else {1, what, ms until the first mesh that frees room expires (or -1)}.
_ADMIT = (
    _SWEEP
    + """
local now, expiry, size = tonumber(ARGV[1]), tonumber(ARGV[2]), tonumber(ARGV[4])
sweep(KEYS[1], KEYS[2], KEYS[3], KEYS[4], now)
local mine = redis.call('ZRANGE', KEYS[1], 0, -1, 'WITHSCORES')
local count, held, first = 0, 0, -1
for i = 1, #mine, 2 do
  count = count + 1
  held = held + tonumber(redis.call('HGET', KEYS[3], mine[i]) or '0')
  if first < 0 then first = tonumber(mine[i + 1]) - now end
end
if count >= tonumber(ARGV[5]) then return {1, 'key-meshes', first} end
if held + size > tonumber(ARGV[6]) then return {1, 'key-bytes', first} end
local total = tonumber(redis.call('GET', KEYS[4]) or '0')
if total + size > tonumber(ARGV[7]) then
  local soonest = redis.call('ZRANGE', KEYS[2], 0, 0, 'WITHSCORES')
  return {1, 'bytes', soonest[2] and (tonumber(soonest[2]) - now) or -1}
end
redis.call('ZADD', KEYS[1], expiry, ARGV[3])
redis.call('ZADD', KEYS[2], expiry, ARGV[3])
redis.call('HSET', KEYS[3], ARGV[3], size)
redis.call('INCRBY', KEYS[4], size)
redis.call('SET', KEYS[5], ARGV[9], 'PX', ARGV[8])
return {0, ''}
"""
)

# KEYS: owner set, all set, record, data; ARGV: new expiry (ms), ttl (ms), id, the renewed
# record (JSON). The renewed record, or nil when the mesh is gone.
_TOUCH = """
if not redis.call('GET', KEYS[3]) then return nil end
redis.call('ZADD', KEYS[1], 'XX', ARGV[1], ARGV[3])
redis.call('ZADD', KEYS[2], 'XX', ARGV[1], ARGV[3])
redis.call('SET', KEYS[3], ARGV[4], 'PX', ARGV[2])
redis.call('PEXPIRE', KEYS[4], ARGV[2])
return ARGV[4]
"""

# KEYS: owner set, all set, sizes, byte count, record, data; ARGV: id. 1 when removed.
_DELETE = """
if redis.call('ZSCORE', KEYS[1], ARGV[1]) == false then return 0 end
local size = tonumber(redis.call('HGET', KEYS[3], ARGV[1]) or '0')
redis.call('ZREM', KEYS[1], ARGV[1])
redis.call('ZREM', KEYS[2], ARGV[1])
redis.call('HDEL', KEYS[3], ARGV[1])
redis.call('DECRBY', KEYS[4], size)
redis.call('DEL', KEYS[5], KEYS[6])
return 1
"""


class RedisMeshStore(MeshStore):
    """Meshes in Redis through `client` (the job store's connection); Redis calls run in
    worker threads so that a 25 MB file never holds the event loop."""

    def __init__(self, client, *, prefix: str = "gabortex", clock=time.time, **limits):
        super().__init__(clock=clock, **limits)
        self.redis = client
        self.prefix = prefix
        self._admit = client.register_script(_ADMIT)
        self._touch = client.register_script(_TOUCH)
        self._delete = client.register_script(_DELETE)

    def _k(self, *parts: str) -> str:
        return ":".join((self.prefix, *parts))

    def _keys(self, owner: str, mesh_id: str) -> dict[str, str]:
        return {
            "owner": self._k("owner", owner, "meshes"),
            "all": self._k("meshes"),
            "sizes": self._k("mesh-sizes"),
            "total": self._k("mesh-bytes"),
            "record": self._k("mesh", mesh_id),
            "data": self._k("mesh", mesh_id, "data"),
        }

    async def _call(self, fn, *args, **kwargs):
        return await call_redis("mesh store", fn, *args, **kwargs)

    @staticmethod
    def _record(raw) -> StoredMesh:
        return StoredMesh.model_validate_json(raw)

    async def put(self, owner: str, data: bytes, found: dict, ttl_s: float) -> StoredMesh:
        stored = self.record(owner, len(data), found, ttl_s)
        now = stored.created
        k = self._keys(owner, stored.id)
        ttl_ms = max(1, int(1000 * ttl_s))
        # the file first, under an id nobody knows yet: the record that makes it visible
        # is written by the admission, atomically with the shares it is counted against
        await self._call(self.redis.set, k["data"], bytes(data), px=ttl_ms)
        answer = await self._call(
            self._admit,
            keys=[k["owner"], k["all"], k["sizes"], k["total"], k["record"]],
            args=[
                int(1000 * now),
                int(1000 * stored.expires),
                stored.id,
                stored.size,
                self.key_meshes,
                self.key_bytes,
                self.max_bytes,
                ttl_ms,
                stored.model_dump_json(),
            ],
        )
        if int(answer[0]) != 0:
            await self._call(self.redis.delete, k["data"])
            wait_ms = int(answer[2])
            raise self.refused(answer[1].decode(), wait_ms / 1000 if wait_ms >= 0 else None)
        return stored

    async def get(self, owner: str, mesh_id: str, touch: bool = False) -> StoredMesh | None:
        return await self._call(self._read, owner, mesh_id, touch)

    def _live(self, raw, owner: str) -> StoredMesh | None:
        """The record in `raw` (JSON, or None) when it is `owner`'s and has not expired by
        its own time (which decides, not Redis's)."""
        if raw is None:
            return None
        stored = self._record(raw)
        return stored if stored.owner == owner and stored.expires > self.clock() else None

    def _read(self, owner: str, mesh_id: str, touch: bool) -> StoredMesh | None:
        """`owner`'s record, renewed by its own ttl_s when `touch`."""
        k = self._keys(owner, mesh_id)
        stored = self._live(self.redis.get(k["record"]), owner)
        if stored is None or not touch:
            return stored
        renewed = stored.model_copy(update={"expires": self.clock() + stored.ttl_s})
        ttl_ms = max(1, int(1000 * stored.ttl_s))
        keys = [k["owner"], k["all"], k["record"], k["data"]]
        args = [int(1000 * renewed.expires), ttl_ms, mesh_id, renewed.model_dump_json()]
        return renewed if self._touch(keys=keys, args=args) is not None else None

    async def data(self, owner: str, mesh_id: str) -> bytes | None:
        """The file, read with its record in one round trip."""
        k = self._keys(owner, mesh_id)
        raw, data = await self._call(self.redis.mget, [k["record"], k["data"]])
        return data if self._live(raw, owner) is not None else None

    async def delete(self, owner: str, mesh_id: str) -> bool:
        k = self._keys(owner, mesh_id)
        keys = [k["owner"], k["all"], k["sizes"], k["total"], k["record"], k["data"]]
        return bool(await self._call(self._delete, keys=keys, args=[mesh_id]))

    async def list(self, owner: str) -> list[StoredMesh]:
        def read():
            now = int(1000 * self.clock())
            ids = self.redis.zrangebyscore(self._k("owner", owner, "meshes"), now, "+inf")
            if not ids:
                return []
            raws = self.redis.mget([self._k("mesh", i.decode()) for i in ids])
            return [s for s in (self._live(r, owner) for r in raws) if s is not None]

        return sorted(await self._call(read), key=lambda s: s.created)

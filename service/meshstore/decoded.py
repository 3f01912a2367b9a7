"""Stored meshes kept decoded in this process: the render's checked mesh on the device,
its smooth normals made and its BVH built, by (id, up axis).

A stored file never changes under its id, so an entry is right for as long as it is
held; the store is still asked on every use (the id may have expired or been deleted, on
any replica), and only a miss reads the file's bytes. Entries are dropped least recently
used first beyond `entries`, and when their mesh is deleted here.
"""

from __future__ import annotations

import threading
from collections import OrderedDict

import numpy as np
import warp as wp

# what a BVH adds per triangle, beside the arrays it is built over: Warp's LBVH keeps
# about two nodes a triangle, 32 bytes each (an estimate: the mesh object's own memory is
# not exposed)
BVH_BYTES_PER_FACE = 64


def held_bytes(value, depth: int = 4) -> int:
    """Bytes of the numpy and Warp arrays `value` holds (its attributes, tuples and lists,
    `depth` levels down, each array once), plus the BVH's estimate for a built ray mesh:
    what keeping a decoded mesh costs the host and the device."""
    seen: set[int] = set()

    def walk(v, d: int) -> int:
        if id(v) in seen or d < 0:
            return 0
        seen.add(id(v))
        if isinstance(v, np.ndarray):
            return int(v.nbytes)
        if isinstance(v, wp.array):
            return int(v.capacity or 0)
        if isinstance(v, (list, tuple)):
            return sum(walk(x, d - 1) for x in v)
        if hasattr(v, "__dict__") and not isinstance(v, type):
            total = sum(walk(x, d - 1) for x in vars(v).values())
            if isinstance(getattr(v, "mesh", None), wp.Mesh):
                total += BVH_BYTES_PER_FACE * len(getattr(v, "faces_np", ()))
            return total
        return 0

    return walk(value, depth)


class DecodedMeshes:
    """An LRU of decoded meshes, at most `entries` of them and `max_bytes` of their
    arrays (`held_bytes`); renders that share an entry only read it (ray casting and
    noise evaluation never write the mesh), so it is shared without copies. A mesh larger
    than `max_bytes` is not held (each render decodes it). Used from the event loop and
    the decode pool: guarded by a lock."""

    def __init__(self, entries: int, max_bytes: int | None = None):
        self.entries = entries
        self.max_bytes = max_bytes
        self._held: OrderedDict = OrderedDict()  # key -> (value, bytes)
        self._lock = threading.Lock()

    def get(self, key):
        with self._lock:
            held = self._held.get(key)
            if held is None:
                return None
            self._held.move_to_end(key)
            return held[0]

    def put(self, key, value) -> None:
        if self.entries == 0:
            return
        size = held_bytes(value)
        if self.max_bytes is not None and size > self.max_bytes:
            return
        with self._lock:
            self._held[key] = (value, size)
            self._held.move_to_end(key)
            while len(self._held) > self.entries or (
                self.max_bytes is not None and self.bytes > self.max_bytes
            ):
                self._held.popitem(last=False)

    @property
    def bytes(self) -> int:
        """Bytes of the arrays held (an estimate, `held_bytes`)."""
        return sum(size for _, size in self._held.values())

    def forget(self, mesh_id: str) -> None:
        """Drop every entry of `mesh_id` (keys are (id, ...))."""
        with self._lock:
            for key in [k for k in self._held if k[0] == mesh_id]:
                del self._held[key]

    def __len__(self) -> int:
        return len(self._held)

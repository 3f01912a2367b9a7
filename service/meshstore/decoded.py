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


class DecodedMeshes:
    """An LRU of decoded meshes; renders that share an entry only read it (ray casting
    and noise evaluation never write the mesh), so it is shared without copies. Used from
    the event loop and the decode pool: guarded by a lock."""

    def __init__(self, entries: int):
        self.entries = entries
        self._held: OrderedDict = OrderedDict()
        self._lock = threading.Lock()

    def get(self, key):
        with self._lock:
            value = self._held.get(key)
            if value is not None:
                self._held.move_to_end(key)
            return value

    def put(self, key, value) -> None:
        if self.entries == 0:
            return
        with self._lock:
            self._held[key] = value
            self._held.move_to_end(key)
            while len(self._held) > self.entries:
                self._held.popitem(last=False)

    def forget(self, mesh_id: str) -> None:
        """Drop every entry of `mesh_id` (keys are (id, ...))."""
        with self._lock:
            for key in [k for k in self._held if k[0] == mesh_id]:
                del self._held[key]

    def __len__(self) -> int:
        return len(self._held)

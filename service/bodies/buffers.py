"""Large body buffers kept between requests (`BodyBuffers`)."""

from __future__ import annotations

import threading

import numpy as np

TAKEN = "gabortex.body_buffers"  # the scope's list of the buffers a request took


class BodyBuffers:
    """Buffers for large bodies read into one piece (a raw .npy points body), kept between
    requests up to `keep_bytes` in all.

    A new buffer is new memory: the kernel maps and zeroes each of its pages when the
    body's copy first touches it, and on a GPU machine that took most of the receipt of a
    137 MiB body (the faults, not the copy). A kept buffer has its pages. A request's
    buffers come back when it ends (`give_back`); a worker of a request that ended early (a
    time limit) may still read one while the next request fills it, and its values then
    go to nobody. Bodies under MIN_BYTES, or whose block (STEP bytes at a time) would be
    over `keep_bytes`, get a buffer of their own.
    """

    MIN_BYTES = 8 << 20
    STEP = 16 << 20  # capacities in steps, so that bodies of nearby sizes share buffers

    def __init__(self, keep_bytes: int):
        self.keep_bytes = keep_bytes
        self._free: list[np.ndarray] = []  # oldest first
        self._lock = threading.Lock()

    def take(self, n: int, scope: dict) -> np.ndarray:
        """A uint8 buffer of n bytes (contents undefined), held by the request of `scope`."""
        size = -(-n // self.STEP) * self.STEP
        if n < self.MIN_BYTES or size > self.keep_bytes:  # a block kept would drop the rest
            return np.empty(n, np.uint8)
        with self._lock:
            fits = [b for b in self._free if n <= len(b) <= 2 * n]
            block = min(fits, key=len) if fits else None
            if block is not None:
                self._free.remove(block)
        if block is None:
            block = np.empty(size, np.uint8)
        scope.setdefault(TAKEN, []).append(block)
        return block[:n]

    def give_back(self, scope: dict) -> None:
        """Keep the buffers the request of `scope` took, the oldest dropped past keep_bytes."""
        blocks = scope.pop(TAKEN, ())
        with self._lock:
            self._free.extend(blocks)
            while sum(len(b) for b in self._free) > self.keep_bytes:
                self._free.pop(0)

    def kept_bytes(self) -> int:
        with self._lock:
            return sum(len(b) for b in self._free)

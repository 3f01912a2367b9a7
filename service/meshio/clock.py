"""Decoding that stops when its request does: readers call `checkpoint()` between
blocks of their work (polygons, nodes, list records), and it raises `Stopped` once the
request's decoding has run out of time or its client has left (`stopping_when`, set by
the thread that decodes). Outside such a thread it does nothing, so the readers run the
same in tests and tools."""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Callable

_local = threading.local()


class Stopped(Exception):
    """The decoding's request ran out of time or was abandoned: the reader stops here."""


def checkpoint() -> None:
    """Raise `Stopped` when the decoding of this thread's request should stop."""
    should_stop = getattr(_local, "should_stop", None)
    if should_stop is not None and should_stop():
        raise Stopped()


@contextlib.contextmanager
def stopping_when(should_stop: Callable[[], bool]):
    """Within the block, `checkpoint()` in this thread stops once `should_stop()`."""
    before = getattr(_local, "should_stop", None)
    _local.should_stop = should_stop
    try:
        yield
    finally:
        _local.should_stop = before

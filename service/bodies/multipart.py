"""A body read once into one buffer, and multipart/form-data split in place: each part a
view of that buffer (no spooled file written and read back)."""

from __future__ import annotations

import numpy as np
from fastapi import Request

from service.problems import Problem


class BodyBuffer:
    """A body of announced length (Content-Length; the body-size middleware has bounded
    it) read part by part into one buffer allocated once, so that a reader may use the
    body's start while the rest arrives (`fill` up to a byte count).

    array : the buffer as a uint8 numpy array rather than a bytearray (for bodies that are
    only viewed, not searched): numpy neither zero-fills it first nor faults it in 4 KiB
    pages (it asks for huge pages), which fills a 144 MB body 2-4x faster here.
    """

    def __init__(self, request: Request, length: int, array: bool = False, buffers=None):
        """buffers : the `BodyBuffers` a numpy buffer comes from (held by the request)."""
        if not array:
            self.buf = bytearray(length)
        elif buffers is None:
            self.buf = np.empty(length, np.uint8)
        else:
            self.buf = buffers.take(length, request.scope)
        self.seen = 0  # bytes of the body in `buf` so far
        self._view = memoryview(self.buf)
        self._parts = request.stream().__aiter__()

    async def fill(self, upto: int) -> int:
        """Read parts until `upto` bytes (at most the body's length) are in; the bytes in.
        A body that ends short of its length, or goes past it, is a 400."""
        upto = min(upto, len(self.buf))
        while self.seen < upto:
            try:
                piece = await self._parts.__anext__()
            except StopAsyncIteration:
                raise Problem(400, "body: shorter than its Content-Length", field="body") from None
            end = self.seen + len(piece)
            if end > len(self.buf):
                raise Problem(400, "body: longer than its Content-Length", field="body")
            self._view[self.seen : end] = piece
            self.seen = end
        return self.seen

    async def finish(self) -> None:
        """Read the rest, to the stream's end (a 400 where it ends short or runs past)."""
        await self.fill(len(self.buf))
        async for piece in self._parts:  # the stream's last (empty) part
            if piece:
                raise Problem(400, "body: longer than its Content-Length", field="body")


def announced_length(request: Request) -> int | None:
    """The body's Content-Length, or None (chunked)."""
    length = request.headers.get("content-length", "")
    return int(length) if length.isdigit() else None


async def read_body(request: Request, array: bool = False) -> bytearray | np.ndarray:
    """The whole body in one buffer: allocated once at Content-Length when the request
    announces it (`BodyBuffer`; array: a uint8 numpy array), grown otherwise."""
    length = announced_length(request)
    if length is not None:
        body = BodyBuffer(request, length, array)
        await body.finish()
        return body.buf
    buf = bytearray()
    async for piece in request.stream():
        buf += piece
    return buf


def split_multipart(body: bytearray, content_type: str, max_parts: int) -> dict:
    """name -> (filename or None, data) of each part of a multipart/form-data body.

    python-multipart's parser runs over the body in one call: its data callbacks then give
    spans of `body` itself, so a part's data is a view of it (no copy, no spooled file);
    the rare part whose data the parser hands out of its own buffer is joined. The first
    part of a repeated name counts; more than `max_parts` parts is a 413.
    """
    from python_multipart.multipart import MultipartParser, parse_options_header

    _, options = parse_options_header(content_type)
    boundary = options.get(b"boundary")
    if not boundary:
        raise Problem(400, "body: multipart without a boundary", field="body")
    parts: list = []  # [headers dict, [pieces]]
    header = [b"", b""]

    def on_part_begin():
        if len(parts) >= max_parts:
            raise Problem(413, f"body: more than {max_parts} multipart parts", field="body")
        parts.append([{}, []])

    def on_header_field(data, start, end):
        header[0] += data[start:end]

    def on_header_value(data, start, end):
        header[1] += data[start:end]

    def on_header_end():
        parts[-1][0][bytes(header[0]).lower()] = bytes(header[1])
        header[0], header[1] = b"", b""

    def on_part_data(data, start, end):
        parts[-1][1].append((data, start, end))

    parser = MultipartParser(
        boundary,
        {
            "on_part_begin": on_part_begin,
            "on_header_field": on_header_field,
            "on_header_value": on_header_value,
            "on_header_end": on_header_end,
            "on_part_data": on_part_data,
        },
    )
    try:
        parser.write(body)
        parser.finalize()
    except Problem:
        raise
    except Exception as exc:
        detail = "body: not a readable multipart body (parts, boundaries or part headers)"
        raise Problem(400, detail, field="body") from exc
    out = {}
    whole = memoryview(body)
    for headers, pieces in parts:
        _, disposition = parse_options_header(headers.get(b"content-disposition", b""))
        name = disposition.get(b"name", b"").decode("latin-1")
        filename = disposition.get(b"filename")
        if len(pieces) == 1 and pieces[0][0] is body:
            data = whole[pieces[0][1] : pieces[0][2]]
        else:
            data = b"".join(bytes(d[s:e]) for d, s, e in pieces)
        out.setdefault(name, (filename, data))
    return out

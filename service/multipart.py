"""Multipart bodies parsed off the event loop.

Starlette's `request.form()` runs python-multipart's parser on the event loop as the body
arrives, so a large upload costs the loop its parsing time (boundary search and part
copies over every byte). Here the body is only collected on the loop (through the body
size and body deadline middlewares, like any body), and parsed in a worker thread by
python-multipart with starlette's own part callbacks (field and file limits, names,
spooled files), written synchronously there. The result is starlette's `FormData` of
strings and `UploadFile`s, as `request.form()` gives.

The body is held in memory while it is parsed (at most `GABORTEX_MAX_BODY_BYTES`), each
chunk dropped as soon as the parser has consumed it; file parts go to spooled temporary
files (on disk above 1 MiB).
"""

from __future__ import annotations

import asyncio
import codecs
from collections import deque

from fastapi import Request
from python_multipart.exceptions import FormParserError
from python_multipart.multipart import MultipartParser, parse_options_header
from starlette.datastructures import FormData, Headers
from starlette.formparsers import MultiPartException, MultiPartParser

from .problems import Problem

_CALLBACKS = (
    "on_part_begin",
    "on_part_data",
    "on_part_end",
    "on_header_field",
    "on_header_value",
    "on_header_end",
    "on_headers_finished",
    "on_end",
)


class _ThreadedParser(MultiPartParser):
    """starlette's multipart callbacks, fed from chunks in hand by a worker thread."""

    def parse_chunks(self, chunks: deque[bytes]) -> FormData:
        _, params = parse_options_header(self.headers["content-type"])
        charset = params.get(b"charset", b"utf-8")
        try:
            self._charset = codecs.lookup(charset.decode("latin-1")).name
        except LookupError:
            self._charset = "latin-1"
        boundary = params.get(b"boundary")
        if not boundary:
            raise MultiPartException("Missing boundary in multipart.")
        parser = MultipartParser(boundary, {name: getattr(self, name) for name in _CALLBACKS})
        try:
            while chunks:
                parser.write(chunks.popleft())  # each chunk freed once it is parsed
                for part, data in self._file_parts_to_write:
                    part.file.file.write(data)
                    part.file.size += len(data)
                for part in self._file_parts_to_finish:
                    part.file.file.seek(0)
                self._file_parts_to_write.clear()
                self._file_parts_to_finish.clear()
            parser.finalize()
        except BaseException as exc:
            for file in self._files_to_close_on_error:
                file.close()
            if isinstance(exc, FormParserError):
                raise MultiPartException("Invalid multipart data.") from exc
            raise
        return FormData(self.items)


def parse_form(chunks: deque[bytes], headers: Headers, max_files: int, max_fields: int):
    """FormData from a whole multipart body (in `chunks`, consumed); 400 naming `body` when
    it is malformed or over the part limits."""
    try:
        return _ThreadedParser(
            headers, None, max_files=max_files, max_fields=max_fields
        ).parse_chunks(chunks)
    except MultiPartException as exc:
        raise Problem(400, f"body: {exc.message}", field="body") from exc


async def read_form(request: Request, max_files: int, max_fields: int) -> FormData:
    """The request's multipart form, its body read on the loop and parsed in a thread."""
    chunks: deque[bytes] = deque()
    async for chunk in request.stream():
        if chunk:
            chunks.append(chunk)
    return await asyncio.to_thread(parse_form, chunks, request.headers, max_files, max_fields)

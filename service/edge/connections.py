"""Slow clients: deadlines for request headers and bodies (408), and the connection cap.

A connection that holds a request open without sending it (idle after connecting, headers
a byte at a time, a body trickling in) would otherwise hold its socket and memory forever.

- Headers: uvicorn's HTTP/1.1 protocol, subclassed (httptools, its C parser, where it is
  installed; h11, pure Python, otherwise or by `GABORTEX_HTTP_PROTOCOL=h11`), arms a timer
  when a connection opens and after every response; a request whose headers are not
  complete when it fires is answered 408 (problem+json) and the connection closed. The
  timer and the cap below are one mixin (`_ConnectionRules`) over both protocols; each
  subclass only says where its parser completes a request's headers.
- Bodies: `BodyTimeout` (ASGI middleware) gives each part of a body `idle_s` to arrive
  and, after the first `idle_s`, requires an average of `min_rate` bytes per second; a
  slower body is a 408 naming `body`. Once the body is complete, receive() passes through
  untouched (server-sent event streams wait on it for disconnects).
- Refused bodies: `DrainRefusedBody` (ASGI middleware) reads and drops what is left of
  a request's body before a response that came before the body was read (401, 413, 415,
  422 from the headers or the first part) goes out. A server that answers and closes with
  the body still arriving makes the kernel reset the connection, and the client (or a
  balancer in front) still writing the body gets that reset instead of the answer; nginx
  counts it as the replica failing and answers 502. This is HTTP/1.1's lingering close
  (RFC 9112 sec. 9.6), bounded in time and bytes.
- Connections: beyond `max_connections` open connections (or requests in flight) a
  request is answered 503 problem+json with Retry-After and its connection closed. This is
  uvicorn's `limit_concurrency` test, made by the protocol subclass around the app: uvicorn
  itself answers a plain-text 503 from a module-level app it picks inside `handle_events`,
  with no hook to replace it, so the subclass takes the limit over (uvicorn's check off)
  and answers in the app's own format.
- Body parts: the httptools subclass hands each part on as the parser's bytes, where
  uvicorn would copy it into a bytearray and out again (`on_body`).

All of them are settings: `GABORTEX_HEADER_TIMEOUT_S`, `GABORTEX_BODY_IDLE_TIMEOUT_S`,
`GABORTEX_MIN_BODY_RATE`, `GABORTEX_MAX_CONNECTIONS`, `GABORTEX_KEEP_ALIVE_S`, and the
protocol `GABORTEX_HTTP_PROTOCOL`.
"""

from __future__ import annotations

import asyncio
import json
import logging

import h11
from uvicorn.protocols.http.h11_impl import H11Protocol

try:  # the C parser: uvicorn's `[standard]` extra, or `httptools` on its own
    from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol
except ImportError:
    HttpToolsProtocol = None

from service.problems import PROBLEM_BASE, PROBLEM_JSON, Problem, send_problem

log = logging.getLogger("service")


def _timeout_response(detail: str) -> bytes:
    body = json.dumps(
        {
            "type": PROBLEM_BASE + "request-timeout",
            "title": "Request timeout",
            "status": 408,
            "detail": detail,
            "errors": [{"field": "headers", "message": detail}],
        }
    ).encode()
    head = (
        "HTTP/1.1 408 Request Timeout\r\n"
        f"content-type: {PROBLEM_JSON}\r\ncontent-length: {len(body)}\r\nconnection: close\r\n\r\n"
    )
    return head.encode() + body


class _ConnectionRules:
    """The header deadline and the connection cap, for either of uvicorn's HTTP/1.1
    protocols: mixed in ahead of it. A protocol subclass says when a request's headers are
    in (it cancels the timer there) and whether it is between requests
    (`_between_requests`); the rest is here once."""

    header_timeout_s: float = 10.0
    _header_timer: asyncio.TimerHandle | None = None

    def __init__(self, config, server_state, app_state, _loop=None) -> None:
        super().__init__(config, server_state, app_state, _loop)
        self.connection_cap = self.limit_concurrency
        self.limit_concurrency = None  # uvicorn's plain-text 503 off: `_capped` answers
        if self.connection_cap is not None:
            self.app = _capped(self.app, self)

    def connection_made(self, transport) -> None:
        super().connection_made(transport)
        self._arm_header_timer()

    def connection_lost(self, exc) -> None:
        self._cancel_header_timer()
        super().connection_lost(exc)

    def on_response_complete(self) -> None:
        super().on_response_complete()
        if not self.transport.is_closing() and self._between_requests():
            self._arm_header_timer()  # the next request on this connection

    def _between_requests(self) -> bool:
        """No request's headers are in that has not been answered yet."""
        return self.cycle is None or self.cycle.response_complete

    def _arm_header_timer(self) -> None:
        self._cancel_header_timer()
        self._header_timer = self.loop.call_later(self.header_timeout_s, self._header_deadline)

    def _cancel_header_timer(self) -> None:
        if self._header_timer is not None:
            self._header_timer.cancel()
            self._header_timer = None

    def _header_deadline(self) -> None:
        self._header_timer = None
        if self.transport.is_closing() or not self._between_requests():
            return  # a response being written (pipelining) re-arms the timer at its end
        detail = f"headers: not complete within {self.header_timeout_s:g} s"
        self.transport.write(_timeout_response(detail))
        self.transport.close()


class HeaderDeadlineH11(_ConnectionRules, H11Protocol):
    """uvicorn's h11 protocol (pure Python) with the header deadline and connection cap."""

    def handle_events(self) -> None:
        super().handle_events()
        if self.conn.their_state is not h11.IDLE:  # the request line and headers are in
            self._cancel_header_timer()

    def _between_requests(self) -> bool:
        # h11 holds a pipelined request's headers before uvicorn makes its cycle
        return self.conn.their_state is h11.IDLE and super()._between_requests()


if HttpToolsProtocol is not None:

    class HeaderDeadlineHttpTools(_ConnectionRules, HttpToolsProtocol):
        """uvicorn's httptools protocol (llhttp, in C) with the header deadline and
        connection cap. Its parser makes a request's cycle the moment the headers are in
        (pipelined ones too, queued), so `self.cycle` alone tells between requests."""

        def on_headers_complete(self) -> None:
            self._cancel_header_timer()
            super().on_headers_complete()

        def on_body(self, body: bytes) -> None:
            """A body part kept as the parser's own bytes.

            uvicorn adds each part to the cycle's bytearray (`+=`), and its receive()
            copies that bytearray into the bytes it hands on: two copies of every byte of
            a body. An empty bytes in the bytearray's place makes both free for a part
            that arrives alone, as those of a large body do (`b"" + part` is `part`, and
            `bytes(part)` is `part`); parts that meet before a receive() are joined once.
            uvicorn puts a fresh bytearray back after each receive()."""
            cycle = self.cycle
            if cycle is not None and not cycle.body:
                cycle.body = b""
            super().on_body(body)


class DrainRefusedBody:
    """ASGI middleware: before a response starts on a request whose body has not all been
    read, read the rest (at most `max_s` seconds and `max_bytes`) and drop it, so that the
    client is done sending when the answer and the close come.

    Not drained: a 408 (the body is what is too slow), a body declared longer than
    `max_bytes` (such a client gets the reset; reading it would take too long), and a
    request waiting for `100 Continue` whose body nobody asked for (reading would invite
    it). Draining stops at a disconnect, at `max_s`, or when the body ends; a response whose
    body was not read to its end closes its connection.

    The connection cap's 503 (`_capped`) is answered outside this middleware, without a
    drain: reading a body there would hold a task beyond the cap. A client still sending
    may get a reset for it, which nginx retries on the other replica as an error.
    """

    def __init__(self, app, max_s: float = 5.0, max_bytes: int = 1 << 30):
        self.app = app
        self.max_s = max_s
        self.max_bytes = max_bytes

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        headers = dict(scope.get("headers") or [])
        length = headers.get(b"content-length", b"")
        declared = int(length) if length.isdigit() else None
        has_body = b"transfer-encoding" in headers or bool(declared)
        if not has_body:
            return await self.app(scope, receive, send)
        expects_continue = headers.get(b"expect", b"").lower() == b"100-continue"
        asked = False
        complete = False
        receiving = 0

        async def tracked():
            nonlocal asked, complete, receiving
            asked = True
            receiving += 1
            try:
                message = await receive()
            finally:
                receiving -= 1
            if message["type"] != "http.request" or not message.get("more_body", False):
                complete = True
            return message

        async def draining_send(message):
            nonlocal complete
            if message["type"] == "http.response.start" and not complete:
                complete = True  # one drain, whatever it finds
                drainable = (
                    message["status"] != 408
                    and not (expects_continue and not asked)
                    and (declared is None or declared <= self.max_bytes)
                )
                # (while the app is inside receive() itself, the body is its business)
                if not receiving and not (drainable and await self._drain(receive)):
                    message = _closing(message)
            await send(message)

        await self.app(scope, tracked, draining_send)

    async def _drain(self, receive) -> bool:
        """Whether the body ended (or the client left) within the bounds: one deadline for
        the whole drain, not a timer per part."""
        read = 0
        try:
            async with asyncio.timeout(self.max_s):
                while read <= self.max_bytes:
                    message = await receive()
                    if message["type"] != "http.request":
                        return True
                    read += len(message.get("body", b""))
                    if not message.get("more_body", False):
                        return True
        except TimeoutError:
            return False
        return False


def _closing(start: dict) -> dict:
    """A response start that closes its connection: a body left unread would otherwise be
    read and dropped by uvicorn for as long as the client sends it (no deadline applies
    once a response is out)."""
    headers = list(start.get("headers") or [])
    if not any(k.lower() == b"connection" for k, _ in headers):
        headers.append((b"connection", b"close"))
    return {**start, "headers": headers}


def _capped(app, protocol: _ConnectionRules):
    """`app` behind uvicorn's concurrency test (open connections, requests in flight),
    answering 503 problem+json beyond the cap."""

    async def capped(scope, receive, send):
        cap = protocol.connection_cap
        # uvicorn tests before it starts the request's task; here the task is counted
        if scope["type"] == "http" and (
            len(protocol.connections) >= cap or len(protocol.tasks) > cap
        ):
            log.warning("connection cap (%d) reached: 503", cap)
            detail = f"connections: more than this server's {cap} at once; retry later"
            problem = Problem(
                503,
                detail,
                field="connections",
                kind="unavailable",
                headers={"Retry-After": "1", "connection": "close"},
            )
            return await send_problem(scope, send, problem)
        return await app(scope, receive, send)

    return capped


def protocol_class(header_timeout_s: float, http: str = "auto") -> type[_ConnectionRules]:
    """The protocol class for uvicorn's `http=`: `http` is 'httptools', 'h11', or 'auto'
    (httptools where it is installed, else h11), with this header deadline."""
    if http == "auto":
        http = "h11" if HttpToolsProtocol is None else "httptools"
    if http == "httptools":
        if HttpToolsProtocol is None:
            raise RuntimeError("GABORTEX_HTTP_PROTOCOL=httptools: httptools is not installed")
        base: type[_ConnectionRules] = HeaderDeadlineHttpTools
    elif http == "h11":
        base = HeaderDeadlineH11
    else:
        raise ValueError(f"unknown HTTP protocol {http!r}: 'auto', 'httptools' or 'h11'")
    name = "Gabortex" + base.__name__.removeprefix("HeaderDeadline")
    return type(name, (base,), {"header_timeout_s": header_timeout_s})


class _IdleClock:
    """The `idle_s` each receive() of one body may wait, kept by one timer for the body.

    A receive() notes its due time (its start plus `idle_s`) and, when no timer is armed,
    arms one there. The timer, firing, cancels the receives still waiting past their due
    time (the cancellation is taken back and becomes a TimeoutError, as `asyncio.timeout`
    does) and re-arms at the earliest due time left. Parts that keep coming thus cost a dict
    entry each and the timer fires about once per `idle_s`, where `asyncio.wait_for` made a
    task and a timer for every part (a large body comes in thousands of them).
    """

    def __init__(self, loop: asyncio.AbstractEventLoop, idle_s: float):
        self._loop = loop
        self._idle_s = idle_s
        self._due: dict[asyncio.Task, float] = {}  # task waiting in receive() -> due time
        self._expired: set[asyncio.Task] = set()  # cancelled by this clock
        self._timer: asyncio.TimerHandle | None = None

    async def receive(self, receive):
        """receive()'s message, or TimeoutError once it has waited `idle_s`."""
        task = asyncio.current_task()
        cancelling = task.cancelling()
        due = self._loop.time() + self._idle_s
        self._due[task] = due
        if self._timer is None:
            self._timer = self._loop.call_at(due, self._fire)
        try:
            return await receive()
        except asyncio.CancelledError:
            # this clock's cancellation alone: a timeout; another one pending goes on
            if task in self._expired and task.uncancel() <= cancelling:
                raise TimeoutError from None
            raise
        finally:
            del self._due[task]
            self._expired.discard(task)

    def _fire(self) -> None:
        self._timer = None
        now = self._loop.time()
        later = None
        for task, due in self._due.items():
            if task in self._expired:
                continue
            if due <= now:
                self._expired.add(task)
                task.cancel()
            elif later is None or due < later:
                later = due
        if later is not None:
            self._timer = self._loop.call_at(later, self._fire)

    def close(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None


class BodyTimeout:
    """ASGI middleware: a request body that stalls (`idle_s` without a part) or trickles
    (below `min_rate` bytes/s on average after the first `idle_s`) is a 408. One timer per
    body keeps the idle deadline (`_IdleClock`)."""

    def __init__(self, app, idle_s: float, min_rate: float):
        self.app = app
        self.idle_s = idle_s
        self.min_rate = min_rate

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        loop = asyncio.get_running_loop()
        clock = _IdleClock(loop, self.idle_s)
        complete = False
        seen = 0
        start = loop.time()

        async def timed():
            nonlocal complete, seen
            if complete:
                return await receive()
            try:
                message = await clock.receive(receive)
            except TimeoutError:
                raise Problem(
                    408,
                    f"body: no data for {self.idle_s:g} s",
                    field="body",
                    kind="request-timeout",
                    headers={"connection": "close"},
                ) from None
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                complete = not message.get("more_body", False)
                elapsed = loop.time() - start
                if not complete and elapsed > self.idle_s and seen / elapsed < self.min_rate:
                    raise Problem(
                        408,
                        f"body: {seen / elapsed:.0f} bytes/s, slower than the minimum of "
                        f"{self.min_rate:g}",
                        field="body",
                        kind="request-timeout",
                        headers={"connection": "close"},
                    )
            return message

        try:
            await self.app(scope, timed, send)
        finally:
            clock.close()

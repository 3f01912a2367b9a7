"""`BodyTimeout`: which bodies are cut with a 408 naming `body` (a stall, before or after
some data; a trickle below the minimum rate) and which are not (parts that keep coming
past the first idle span, an app slow between its reads, a read after the body's end),
and that a cancellation from elsewhere stays one. On asyncio's loop and on uvloop, whose
timers differ.

An ASGI app reads its body part by part from a receive() that hands out parts on a
schedule: `gaps[k]` seconds before part k, `None` for a stall that never ends.
"""

from __future__ import annotations

import asyncio

import pytest

from service.edge.connections import BodyTimeout
from service.problems import Problem

IDLE_S = 0.2

try:
    import uvloop
except ImportError:  # uvloop is not installed on Windows and PyPy
    uvloop = None

LOOPS = [asyncio.new_event_loop] + ([uvloop.new_event_loop] if uvloop else [])


@pytest.fixture(params=LOOPS, ids=lambda f: f.__module__.split(".")[0])
def run(request):
    def run(coro):
        with asyncio.Runner(loop_factory=request.param) as runner:
            return runner.run(asyncio.wait_for(coro, 10.0))

    return run


def scheduled(gaps, part_bytes=1000):
    """receive() giving part k after gaps[k] s (None: never), then blocking as uvicorn's
    does once the body has ended; `parts` counts what it gave."""
    state = {"parts": 0}

    async def receive():
        k = state["parts"]
        if k >= len(gaps) or gaps[k] is None:
            await asyncio.sleep(3600)
        await asyncio.sleep(gaps[k])
        state["parts"] += 1
        more = state["parts"] < len(gaps)
        return {"type": "http.request", "body": b"x" * part_bytes, "more_body": more}

    return receive, state


def reading_app(think_s: float = 0.0):
    """An app that reads its whole body, `think_s` between parts; its result: the bytes."""
    got = {"bytes": 0}

    async def app(scope, receive, send):
        while True:
            message = await receive()
            got["bytes"] += len(message["body"])
            if not message["more_body"]:
                return
            await asyncio.sleep(think_s)

    return app, got


def timed_out(run, app, receive, min_rate=0.0) -> Problem | None:
    """The 408 `BodyTimeout` raised, or None when the app finished."""
    try:
        run(BodyTimeout(app, IDLE_S, min_rate)({"type": "http"}, receive, None))
    except Problem as exc:
        assert exc.status == 408 and exc.field == "body" and exc.kind == "request-timeout"
        assert exc.headers == {"connection": "close"}
        return exc
    return None


def test_a_body_with_no_data_is_cut(run):
    receive, state = scheduled([None])
    app, _ = reading_app()
    problem = timed_out(run, app, receive)
    assert problem is not None and problem.detail == f"body: no data for {IDLE_S:g} s"
    assert state["parts"] == 0


def test_a_stall_after_data_past_the_first_idle_span_is_cut(run):
    """Parts for ~3 idle spans (the timer fires and re-arms meanwhile), then a stall."""
    gaps = [IDLE_S / 4] * 12 + [None]
    receive, state = scheduled(gaps)
    app, got = reading_app()
    problem = timed_out(run, app, receive)
    assert problem is not None and "no data" in problem.detail
    assert state["parts"] == 12 and got["bytes"] == 12_000


def test_parts_that_keep_coming_are_not_cut(run):
    receive, state = scheduled([IDLE_S / 4] * 16)
    app, got = reading_app()
    assert timed_out(run, app, receive) is None
    assert got["bytes"] == 16_000


def test_an_app_slow_between_reads_is_not_cut(run):
    """The idle span counts while the app waits in receive() only: an app that works for
    longer than it between parts (whose parts are ready) is no stalled client."""
    receive, _ = scheduled([0.0] * 4)
    app, got = reading_app(think_s=2 * IDLE_S)
    assert timed_out(run, app, receive) is None
    assert got["bytes"] == 4000


def test_a_trickle_below_the_minimum_rate_is_cut(run):
    # 1000 bytes per IDLE_S / 4: 20,000 bytes/s, against a minimum of 50,000
    receive, state = scheduled([IDLE_S / 4] * 40)
    app, _ = reading_app()
    problem = timed_out(run, app, receive, min_rate=50_000.0)
    assert problem is not None and "slower than the minimum of 50000" in problem.detail
    # the first idle span is free; cut at the first part after it
    assert 4 <= state["parts"] <= 8


def test_a_read_after_the_body_ended_waits_as_long_as_it_takes(run):
    """Once the body is complete, receive() is the server's (a disconnect listener)."""

    async def receive():
        if state["ended"]:
            await asyncio.sleep(3 * IDLE_S)
            return {"type": "http.disconnect"}
        state["ended"] = True
        return {"type": "http.request", "body": b"x", "more_body": False}

    state = {"ended": False}
    seen = []

    async def app(scope, receive, send):
        seen.append(await receive())
        seen.append(await receive())

    assert timed_out(run, app, receive) is None
    assert [m["type"] for m in seen] == ["http.request", "http.disconnect"]


def test_a_cancellation_from_elsewhere_stays_a_cancellation(run):
    """A task cancelled while it waits for a part (the client left, the server stops) is
    cancelled, not answered 408, and the clock's timer then fires on nothing."""
    receive, _ = scheduled([None])
    outcome = []

    async def app(scope, receive, send):
        reader = asyncio.ensure_future(receive())
        await asyncio.sleep(IDLE_S / 2)
        reader.cancel()
        try:
            await reader
        except asyncio.CancelledError:
            outcome.append("cancelled")
        await asyncio.sleep(IDLE_S)  # past the reader's due time

    assert timed_out(run, app, receive) is None
    assert outcome == ["cancelled"]


def test_two_readers_each_get_their_own_idle_span(run):
    """A second receive() while one waits (a listener beside the reader): each is cut
    `idle_s` after its own start."""
    receive, _ = scheduled([None])
    ends = []

    async def app(scope, receive, send):
        loop = asyncio.get_running_loop()

        async def read(delay):
            await asyncio.sleep(delay)
            start = loop.time()
            try:
                await receive()
            except Problem:
                ends.append((delay, loop.time() - start))

        await asyncio.gather(read(0.0), read(IDLE_S / 2))

    assert timed_out(run, app, receive) is None
    assert [d for d, _ in sorted(ends)] == [0.0, IDLE_S / 2]
    assert all(waited >= IDLE_S * 0.95 for _, waited in ends)

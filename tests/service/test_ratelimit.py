"""The per-key token bucket (service/ratelimit.py): rate syntax, bursts, refill, waits."""

from __future__ import annotations

import asyncio

import pytest

from service.edge.ratelimit import Rate, TokenBuckets, parse_rate, retry_after


def test_rates_parse_and_bad_ones_are_refused():
    assert parse_rate("120/minute") == Rate(120, 60.0)
    assert parse_rate("5/s") == Rate(5, 1.0)
    assert parse_rate(" 2 / hour ") == Rate(2, 3600.0)
    assert parse_rate("off") is None and parse_rate(None) is None
    for bad in ("0/second", "10", "10/fortnight", "-1/s", "1.5/s"):
        with pytest.raises(ValueError):
            parse_rate(bad)


def test_a_bucket_allows_a_burst_then_its_rate_and_says_when():
    now = [0.0]
    buckets = TokenBuckets(Rate(3, 6.0), clock=lambda: now[0])  # a token every 2 s
    assert [buckets.take("a") for _ in range(3)] == [0.0, 0.0, 0.0]
    assert buckets.take("a") == pytest.approx(2.0)
    assert buckets.take("b") == 0.0  # one bucket per key
    now[0] = 1.5
    assert buckets.take("a") == pytest.approx(0.5)  # 0.75 of a token: 0.5 s to go
    now[0] = 2.0
    assert buckets.take("a") == 0.0
    now[0] = 100.0  # refilled, but never beyond the burst
    assert [buckets.take("a") for _ in range(4)][-1] == pytest.approx(2.0)
    assert retry_after(0.01) == "1" and retry_after(2.0) == "2" and retry_after(2.01) == "3"


def test_a_bad_rate_setting_is_refused_at_start_up():
    from pydantic import ValidationError

    from service.config import Settings

    with pytest.raises(ValidationError, match="key_rate"):
        Settings(key_rate="many/second")
    assert Settings(key_rate="off").key_rate == "off"


def test_shared_key_limits_count_in_this_process_while_redis_is_unreachable():
    """No Redis where the job store says: the key is still bounded (this process's counts),
    no request fails for it, and Redis is not asked again for a while."""
    from server_process import free_port

    from service.edge.ratelimit import RedisKeyLimits

    async def main():
        limits = RedisKeyLimits(f"redis://127.0.0.1:{free_port()}/0", Rate(2, 60.0))
        assert [await limits.take("k") > 0 for _ in range(3)] == [False, False, True]
        assert not limits._up()  # the next calls count here without trying Redis
        hold = await limits.acquire("k", "requests", 1)
        assert hold is not None and not hold.shared
        assert await limits.acquire("k", "requests", 1) is None
        assert await limits.acquire("other", "requests", 1) is not None
        await limits.release(hold)
        assert await limits.acquire("k", "requests", 1) is not None

    asyncio.run(main())

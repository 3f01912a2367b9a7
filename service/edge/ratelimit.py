"""Per-key request rates: a token bucket per API key (429 with Retry-After beyond).

`GABORTEX_KEY_RATE` reads `N/second`, `N/minute` or `N/hour` (`off` disables it). Each
key's bucket holds at most N tokens and refills at N per period; a request takes one
token. So a key may send a burst of N requests, then N per period on average, and a
refused request learns from the bucket when its next token arrives (Retry-After, whole
seconds rounded up). Buckets live in memory, one per key seen (keys are configured, so
their number is bounded; in open mode every client shares one).

`KeyLimits` holds a key's rate and its counts of things held at once (requests in flight,
event streams) for one process. Behind a load balancer each process would grant a key
its whole budget: `RedisKeyLimits` keeps them in the Redis of the job store instead, so
that every process that shares it shares one budget per key. Its bucket is the same token
bucket, taken by a Lua script on Redis's clock; a count is a sorted set of holds, each
with a lease that its process renews while it holds it, so that the holds of a process
that died lapse. Redis unreachable: the process's own counts apply meanwhile (logged), so
that a key is still bounded and no request fails for it; Redis is tried again after
`retry_s`, so that an unreachable one costs no request its connection timeout.
"""

from __future__ import annotations

import asyncio
import logging
import math
import re
import secrets
import time
from dataclasses import dataclass

log = logging.getLogger("service")

PERIODS = {"s": 1.0, "second": 1.0, "m": 60.0, "minute": 60.0, "h": 3600.0, "hour": 3600.0}
_RATE = re.compile(r"^\s*(\d+)\s*/\s*([a-z]+)\s*$")


@dataclass(frozen=True)
class Rate:
    """`count` requests per `period_s` seconds (also the size of a burst)."""

    count: int
    period_s: float

    @property
    def per_second(self) -> float:
        return self.count / self.period_s


def parse_rate(text: str | None) -> Rate | None:
    """`"120/minute"` -> Rate(120, 60.0); None, "" or "off" -> None; ValueError otherwise."""
    if text is None or text.strip().lower() in ("", "off", "none"):
        return None
    m = _RATE.match(text.lower())
    if not m or m.group(2) not in PERIODS or int(m.group(1)) < 1:
        raise ValueError(f"a rate reads N/second, N/minute or N/hour (N >= 1), got {text!r}")
    return Rate(int(m.group(1)), PERIODS[m.group(2)])


class TokenBuckets:
    """One token bucket per key; `take(key)` -> 0.0 when admitted, else the seconds until
    the key's next token. `clock` (monotonic seconds) can be replaced in tests."""

    def __init__(self, rate: Rate, clock=time.monotonic):
        self.rate = rate
        self.clock = clock
        self._buckets: dict[str, tuple[float, float]] = {}  # key -> (tokens, at)

    def take(self, key: str) -> float:
        now = self.clock()
        tokens, at = self._buckets.get(key, (float(self.rate.count), now))
        tokens = min(float(self.rate.count), tokens + (now - at) * self.rate.per_second)
        if tokens >= 1.0:
            self._buckets[key] = (tokens - 1.0, now)
            return 0.0
        self._buckets[key] = (tokens, now)
        return (1.0 - tokens) / self.rate.per_second


def retry_after(wait_s: float) -> str:
    """Retry-After for a wait of `wait_s` seconds: whole seconds, at least 1."""
    return str(max(1, math.ceil(wait_s)))


@dataclass(eq=False)
class Hold:
    """One thing held by `owner` of kind `what` (a request in flight, an event stream)."""

    owner: str
    what: str
    token: str = ""
    shared: bool = False  # counted in Redis (else in this process)


class KeyLimits:
    """Per-key rate and counts, in this process. `take` -> seconds to wait (0: admitted);
    `acquire` -> a `Hold`, or None when `owner` holds `limit` of `what` already."""

    def __init__(self, rate: Rate | None, clock=time.monotonic):
        self.rate = rate
        self.buckets = TokenBuckets(rate, clock) if rate is not None else None
        self.counts: dict[tuple[str, str], int] = {}

    async def take(self, owner: str) -> float:
        return self.buckets.take(owner) if self.buckets is not None else 0.0

    async def acquire(self, owner: str, what: str, limit: int) -> Hold | None:
        return self._acquire_here(owner, what, limit)

    async def release(self, hold: Hold) -> None:
        self._release_here(hold)

    def _acquire_here(self, owner: str, what: str, limit: int) -> Hold | None:
        n = self.counts.get((owner, what), 0)
        if n >= limit:
            return None
        self.counts[(owner, what)] = n + 1
        return Hold(owner, what)

    def _release_here(self, hold: Hold) -> None:
        left = self.counts.get((hold.owner, hold.what), 1) - 1
        if left > 0:
            self.counts[(hold.owner, hold.what)] = left
        else:
            self.counts.pop((hold.owner, hold.what), None)


# a token from the bucket of KEYS[1]: ARGV capacity, tokens per ms; returns the ms to wait
_TAKE = """
local t = redis.call('TIME')
local now = tonumber(t[1]) * 1000 + tonumber(t[2]) / 1000
local cap, rate = tonumber(ARGV[1]), tonumber(ARGV[2])
local b = redis.call('HMGET', KEYS[1], 'tokens', 'at')
local tokens, at = tonumber(b[1]) or cap, tonumber(b[2]) or now
tokens = math.min(cap, tokens + math.max(0, now - at) * rate)
local wait = 0
if tokens >= 1 then tokens = tokens - 1 else wait = (1 - tokens) / rate end
redis.call('HSET', KEYS[1], 'tokens', tostring(tokens), 'at', tostring(now))
redis.call('PEXPIRE', KEYS[1], math.ceil(cap / rate) + 1000)
return tostring(wait)
"""

# a hold in the sorted set KEYS[1] (ARGV limit, token, lease ms): 1, or 0 when full
_ACQUIRE = """
local t = redis.call('TIME')
local now = tonumber(t[1]) * 1000 + math.floor(tonumber(t[2]) / 1000)
redis.call('ZREMRANGEBYSCORE', KEYS[1], '-inf', now)
if redis.call('ZCARD', KEYS[1]) >= tonumber(ARGV[1]) then return 0 end
redis.call('ZADD', KEYS[1], now + tonumber(ARGV[3]), ARGV[2])
redis.call('PEXPIRE', KEYS[1], 2 * tonumber(ARGV[3]))
return 1
"""

# the leases of the holds KEYS[i] / ARGV[i + 1] renewed (ARGV[1]: lease ms)
_RENEW = """
local t = redis.call('TIME')
local now = tonumber(t[1]) * 1000 + math.floor(tonumber(t[2]) / 1000)
local lease = tonumber(ARGV[1])
for i, key in ipairs(KEYS) do
  redis.call('ZADD', key, 'XX', now + lease, ARGV[i + 1])
  redis.call('PEXPIRE', key, 2 * lease)
end
return 1
"""


class RedisKeyLimits(KeyLimits):
    """`KeyLimits` kept in Redis (`url`, keys under `prefix`:limit:), shared by every
    process that names them; holds lapse `lease_s` after their process last renewed them."""

    def __init__(self, url: str, rate: Rate | None, prefix: str = "gabortex", lease_s=30.0):
        import redis.asyncio

        super().__init__(rate)
        self.redis = redis.asyncio.Redis.from_url(url, socket_timeout=2, socket_connect_timeout=2)
        self.prefix = prefix
        self.lease_s = lease_s
        self._take_script = self.redis.register_script(_TAKE)
        self._acquire_script = self.redis.register_script(_ACQUIRE)
        self._renew_script = self.redis.register_script(_RENEW)
        self._held: set[Hold] = set()
        self._renewer: asyncio.Task | None = None
        self._warned = 0.0
        self._down_until = 0.0  # Redis failed: counted here until then
        self.retry_s = 5.0

    def _key(self, what: str, owner: str) -> str:
        return f"{self.prefix}:limit:{what}:{owner}"

    def _up(self) -> bool:
        return time.monotonic() >= self._down_until

    def _unreachable(self, exc: Exception) -> None:
        self._down_until = time.monotonic() + self.retry_s
        if time.monotonic() - self._warned > 10.0:  # once in a while, not per request
            self._warned = time.monotonic()
            log.warning("key limits: Redis unreachable (%s); this process counts alone", exc)

    async def take(self, owner: str) -> float:
        if self.rate is None:
            return 0.0
        if not self._up():
            return await super().take(owner)
        import redis

        try:
            args = [self.rate.count, self.rate.per_second / 1000.0]
            wait_ms = await self._take_script(keys=[self._key("rate", owner)], args=args)
            return float(wait_ms) / 1000.0
        except (redis.RedisError, OSError) as exc:
            self._unreachable(exc)
            return await super().take(owner)

    async def acquire(self, owner: str, what: str, limit: int) -> Hold | None:
        if not self._up():
            return self._acquire_here(owner, what, limit)
        import redis

        token = secrets.token_hex(8)
        try:
            args = [limit, token, int(1000 * self.lease_s)]
            if not await self._acquire_script(keys=[self._key(what, owner)], args=args):
                return None
        except (redis.RedisError, OSError) as exc:
            self._unreachable(exc)
            return self._acquire_here(owner, what, limit)
        hold = Hold(owner, what, token, shared=True)
        self._held.add(hold)
        if self._renewer is None or self._renewer.done():
            self._renewer = asyncio.create_task(self._renew())
        return hold

    async def release(self, hold: Hold) -> None:
        if not hold.shared:
            return self._release_here(hold)
        self._held.discard(hold)
        import redis

        try:
            await self.redis.zrem(self._key(hold.what, hold.owner), hold.token)
        except (redis.RedisError, OSError) as exc:  # its lease lapses instead
            self._unreachable(exc)

    async def _renew(self) -> None:
        """Every third of a lease, the leases of this process's holds renewed."""
        import redis

        while self._held:
            await asyncio.sleep(self.lease_s / 3)
            held = list(self._held)
            if not held:
                break
            try:
                keys = [self._key(h.what, h.owner) for h in held]
                await self._renew_script(
                    keys=keys, args=[int(1000 * self.lease_s), *(h.token for h in held)]
                )
            except (redis.RedisError, OSError) as exc:
                self._unreachable(exc)


def key_limits(job_store: str, rate: Rate | None, prefix: str = "gabortex") -> KeyLimits:
    """Where the job store is Redis, the key limits are too (one budget for every
    process); else this process's."""
    if job_store == "memory":
        return KeyLimits(rate)
    return RedisKeyLimits(job_store, rate, prefix)

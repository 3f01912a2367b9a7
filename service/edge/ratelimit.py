"""Per-key request rates: a token bucket per API key (429 with Retry-After beyond).

`GABORTEX_KEY_RATE` reads `N/second`, `N/minute` or `N/hour` (`off` disables it). Each
key's bucket holds at most N tokens and refills at N per period; a request takes one
token. So a key may send a burst of N requests, then N per period on average, and a
refused request learns from the bucket when its next token arrives (Retry-After, whole
seconds rounded up). Buckets live in memory, one per key seen (keys are configured, so
their number is bounded; in open mode every client shares one).
"""

from __future__ import annotations

import math
import re
import time
from dataclasses import dataclass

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

"""API keys: who may call `/v1/*`, and whose jobs are whose.

Keys come from `GABORTEX_API_KEYS` (comma-separated) and/or `GABORTEX_API_KEYS_FILE` (one
entry a line, `#` comments). An entry is a key, or its salted hash
`sha256$<salt hex>$<hex of sha256(salt || key)>` (`python -m service.edge.auth KEY` prints
one), so that the file on disk does not hold usable keys. API keys are long random tokens,
not passwords: one salted SHA-256 is enough to keep them from being read off the file, and
keeps the check per request cheap.

A request presents `Authorization: Bearer <key>`. The key is hashed with every entry's
salt and the digests are compared with `hmac.compare_digest`, all of them, whatever
matches, so that the time taken says nothing about which entry (or which prefix) came
close. The caller's identity (`principal`, `owner_of`) is derived from the key presented,
not from the entry it matched: a key written plain on one replica and hashed on another
is one owner, whose jobs and budget are the same on both.

With no keys configured the service runs open (said at start-up and in `/v1/info`);
`/healthz` and `/readyz` are always open, `/metrics` unless `GABORTEX_METRICS_KEY` is set,
and the documentation (`/docs`, `/openapi.json`) too. Each key may have at most
`key_concurrency` requests in flight, and `key_rate` requests per period (a token bucket,
service/edge/ratelimit.py); beyond either the answer is 429 with Retry-After. Both are
counted in Redis where the job store is Redis (`ratelimit.RedisKeyLimits`), so that two
processes do not grant a key two budgets.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import logging
import secrets
import sys
from dataclasses import dataclass
from pathlib import Path

from service.edge.ratelimit import KeyLimits, Rate, retry_after
from service.problems import PROBLEM_BASE, PROBLEM_JSON

log = logging.getLogger("service")

OPEN = "open"  # the principal of every request when no keys are configured
_SCHEME = "sha256"


@dataclass(frozen=True)
class KeyEntry:
    """One accepted key: its salt and the digest of salt || key."""

    salt: bytes
    digest: bytes


_OWNER_SALT = b"gabortex-owner\0"


def owner_of(key: str) -> str:
    """The principal of a valid `key`: the same whichever form (plain or hashed, any
    salt) the entry it matched has, on every process. An unsalted-by-entry digest is no
    weakness here: API keys are long random tokens, and the principal is never shown."""
    return "key-" + hashlib.sha256(_OWNER_SALT + key.encode()).hexdigest()[:24]


def hash_key(key: str, salt: bytes | None = None) -> str:
    """The file form of `key`: `sha256$<salt hex>$<digest hex>`."""
    salt = secrets.token_bytes(16) if salt is None else salt
    digest = hashlib.sha256(salt + key.encode()).hexdigest()
    return f"{_SCHEME}${salt.hex()}${digest}"


def parse_entry(text: str) -> KeyEntry:
    """A key or its hash (see `hash_key`) as a `KeyEntry`; ValueError when malformed."""
    text = text.strip()
    if text.startswith(_SCHEME + "$"):
        parts = text.split("$")
        if len(parts) != 3:
            raise ValueError("a hashed key reads sha256$<salt hex>$<digest hex>")
        try:
            salt, digest = bytes.fromhex(parts[1]), bytes.fromhex(parts[2])
        except ValueError as exc:
            raise ValueError("a hashed key's salt and digest must be hex") from exc
        if len(digest) != 32:
            raise ValueError("a hashed key's digest must be 64 hex digits")
        return KeyEntry(salt, digest)
    if not text:
        raise ValueError("an empty key")
    salt = hashlib.sha256(b"gabortex-plain-key").digest()[:16]
    return KeyEntry(salt, hashlib.sha256(salt + text.encode()).digest())


def load_entries(keys: str | None, keys_file: Path | str | None) -> list[KeyEntry]:
    """Every configured key (the variable's, then the file's); [] means open mode."""
    texts = [k for k in (keys or "").split(",") if k.strip()]
    if keys_file:
        for line in Path(keys_file).read_text().splitlines():
            line = line.split("#", 1)[0].strip()
            if line:
                texts.append(line)
    return [parse_entry(t) for t in texts]


def match(entries: list[KeyEntry], presented: str) -> KeyEntry | None:
    """The entry `presented` matches, comparing against every entry in constant time."""
    found = None
    raw = presented.encode()
    for entry in entries:
        digest = hashlib.sha256(entry.salt + raw).digest()
        if hmac.compare_digest(digest, entry.digest) and found is None:
            found = entry
    return found


def bearer(headers: dict[bytes, bytes]) -> str | None:
    """The token of an `Authorization: Bearer <token>` header, else None."""
    value = headers.get(b"authorization", b"").decode("latin-1").strip()
    scheme, _, token = value.partition(" ")
    if scheme.lower() != "bearer" or not token.strip():
        return None
    return token.strip()


def _is_protected(path: str) -> bool:
    return path == "/v1" or path.startswith("/v1/")


class ApiKeys:
    """ASGI middleware: 401 on `/v1/*` without a valid key, per-key concurrency (429), and
    `scope["state"]["principal"]` for the routes (job ownership).

    entries : accepted keys ([] = open); metrics_key : the key `/metrics` then needs;
    concurrency : requests in flight per key (429 beyond); rate : requests per period per
    key (None: unlimited); limits : where both are counted (this process by default).
    """

    def __init__(
        self,
        app,
        entries: list[KeyEntry],
        metrics_key: str | None,
        concurrency: int,
        rate: Rate | None = None,
        limits: KeyLimits | None = None,
    ):
        self.app = app
        self.entries = entries
        self.metrics = [parse_entry(metrics_key)] if metrics_key else []
        self.concurrency = concurrency
        self.limits = limits if limits is not None else KeyLimits(rate)

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        path = scope.get("path", "")
        raw = scope.get("headers") or []
        if sum(name == b"authorization" for name, _ in raw) > 1:
            # which one counts would be a guess, and a proxy in front may guess otherwise
            detail = "authorization: more than one Authorization header; send one"
            return await _refuse(scope, send, 400, detail, {"connection": "close"})
        headers = dict(raw)
        if path == "/metrics" and self.metrics and scope.get("method") in ("GET", "HEAD"):
            if match(self.metrics, bearer(headers) or "") is None:
                return await _refuse(scope, send, 401, _detail(headers), _challenge())
            return await self.app(scope, receive, send)
        if not _is_protected(path):
            return await self.app(scope, receive, send)
        if self.entries:
            presented = bearer(headers) or ""
            if match(self.entries, presented) is None:
                return await _refuse(scope, send, 401, _detail(headers), _challenge())
            principal = owner_of(presented)
        else:
            principal = OPEN
        scope.setdefault("state", {})["principal"] = principal
        wait = await self.limits.take(principal)
        if wait > 0.0:
            rate = self.limits.rate
            detail = (
                f"more than {rate.count} requests per {rate.period_s:g} s for this key; "
                f"the next is allowed in {wait:.2f} s"
            )
            return await _refuse(scope, send, 429, detail, {"retry-after": retry_after(wait)})
        if scope.get("method") not in ("POST", "PUT", "PATCH"):
            return await self.app(scope, receive, send)
        # work-making requests count against their key while they are answered
        hold = await self.limits.acquire(principal, "requests", self.concurrency)
        if hold is None:
            detail = f"too many requests in flight for this key ({self.concurrency}); retry later"
            return await _refuse(scope, send, 429, detail, {"retry-after": "1"})
        try:
            await self.app(scope, receive, send)
        finally:
            await self.limits.release(hold)


def _detail(headers) -> str:
    if b"authorization" not in headers:
        return "authorization: missing; send Authorization: Bearer <API key>"
    return "authorization: not a valid API key"


def _challenge() -> dict[str, str]:
    return {"www-authenticate": 'Bearer realm="gabortex"'}


async def _refuse(scope, send, status: int, detail: str, headers: dict[str, str]):
    kind, title = {
        400: ("bad-authorization", "Bad request"),
        401: ("unauthorized", "Unauthorized"),
        429: ("rate-limited", None),
    }[status]
    body = {
        "type": PROBLEM_BASE + kind,
        "title": title or "Too many requests",
        "status": status,
        "detail": detail,
        "instance": scope.get("path", ""),
    }
    if status in (400, 401):
        body["errors"] = [{"field": "authorization", "message": detail}]
    data = json.dumps(body).encode()
    raw = [
        (b"content-type", PROBLEM_JSON.encode()),
        (b"content-length", str(len(data)).encode()),
        *((k.encode(), v.encode()) for k, v in headers.items()),
    ]
    await send({"type": "http.response.start", "status": status, "headers": raw})
    await send({"type": "http.response.body", "body": data})


def principal_of(request) -> str:
    """The caller's identity as `ApiKeys` set it (open mode: `OPEN`)."""
    return request.scope.get("state", {}).get("principal", OPEN)


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit(
            "usage: python -m service.edge.auth KEY  (prints the line for GABORTEX_API_KEYS_FILE)"
        )
    print(hash_key(sys.argv[1]))

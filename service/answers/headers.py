"""Header values made from a file's data (object names): ASCII and bounded.

A name read from an upload can hold anything: characters outside latin-1 (which a header
cannot carry), CR, LF or NUL (which end or break the answer's header block), or tens of
kilobytes (beyond what a balancer in front buffers for headers: nginx's 4 or 8 KiB).
Such text goes out percent-encoded (RFC 3986: the UTF-8 bytes of every character outside
printable ASCII, and of `%` itself, as %XX; `urllib.parse.unquote` gives the text back)
and at most `MAX_HEADER_CHARS` long, ending in `CUT_MARKER` when it was cut.
"""

from __future__ import annotations

import json
import re
import urllib.parse

MAX_HEADER_CHARS = 1024  # per header made from file data
CUT_MARKER = " ...[cut]"
# printable ASCII, `%` aside: every other character is percent-encoded
_SAFE = "".join(chr(c) for c in range(0x20, 0x7F) if chr(c) != "%")
_TOKEN = re.compile(r"^[!#$%&'*+.^_`|~0-9A-Za-z-]+$")
_VALUE = re.compile(r"^[\x20-\x7e]*$")


def header_text(text: str, limit: int = MAX_HEADER_CHARS) -> str:
    """`text` as a header value: percent-encoded, and when longer than `limit`, cut (never
    inside a %XX escape) with `CUT_MARKER` at its end."""
    encoded = urllib.parse.quote(text, safe=_SAFE)
    if len(encoded) <= limit:
        return encoded
    head = encoded[: limit - len(CUT_MARKER)]
    escape = head.rfind("%", len(head) - 2)
    if escape != -1:
        head = head[:escape]
    return head + CUT_MARKER


def _ascii_json(value) -> str:
    # json's ASCII escapes leave DEL as it is, which a header may not hold either
    return json.dumps(value, separators=(",", ":")).replace("\x7f", "\\u007f")


def header_json(items: list[dict], limit: int = MAX_HEADER_CHARS) -> str:
    """A JSON list as a header value: ASCII escapes (`\\u00e9`, `\\n`), and when longer
    than `limit`, the first entries that fit followed by `{"cut": <entries left out>}`."""
    whole = _ascii_json(items)
    if len(whole) <= limit:
        return whole
    kept: list[dict] = []
    for item in items:
        if len(_ascii_json([*kept, item, {"cut": len(items)}])) > limit:
            break
        kept.append(item)
    return _ascii_json([*kept, {"cut": len(items) - len(kept)}])


def check_headers(headers: dict[str, str]) -> dict[str, str]:
    """`headers` as they are when every name is a token and every value printable ASCII;
    a ValueError (a bug here, not the client's) before anything is made of them (a job)."""
    for name, value in headers.items():
        if not _TOKEN.match(name) or not _VALUE.match(value):
            raise ValueError(f"header {name!r}: not a token, or a value outside ASCII")
    return headers

"""Who may drive this server from a web page: the Host a request names, and the page it
comes from (Origin, Sec-Fetch-Site).

A server on a laptop with no keys (`make serve`) is reachable from every page the laptop's
browser opens. A page on another site may POST a multipart form to it (no CORS preflight
is needed for that), and a page whose own name resolves to 127.0.0.1 (DNS rebinding) is,
to the browser, the same origin as the server. So:

- Host: a request must name a host this server answers for (400 naming `host` otherwise):
  loopback addresses and `localhost` (`*.localhost`) always, the host it is bound to, and
  those of `GABORTEX_TRUSTED_HOSTS` (`api.example.com`, `*.example.com`, `*` for any).
  A server bound to a wildcard address (0.0.0.0, ::) serves the network under whatever
  names it has there, so it trusts any Host unless the setting lists them. Starlette's
  TrustedHostMiddleware makes the same test but answers plain text; the patterns here
  read as its do.
- Cross-site requests: a request whose `Origin` is not this server's own (scheme aside,
  the netloc of its Host) nor one of `GABORTEX_ALLOWED_ORIGINS` is a 403 naming `origin`;
  a request without Origin that the browser marks `Sec-Fetch-Site: cross-site` or
  `same-site` is a 403 naming `sec-fetch-site`, unless it is a GET or HEAD navigation (a
  link to /docs from elsewhere). The designer page (`/ui/`) is served from the server's
  own origin and is never refused. Clients that are not browsers send neither header.
- Redirects: the trailing-slash redirect's `Location` goes out as a path, never as a URL
  built from the client's Host.

Allowed origins also get CORS (Starlette's CORSMiddleware, inside this one): a page there
may send JSON and Authorization and read the answers and the service's headers.
"""

from __future__ import annotations

import ipaddress
import logging
import urllib.parse

from service.problems import Problem, send_problem

log = logging.getLogger("service")

WILDCARD_BINDS = ("0.0.0.0", "::", "")
# the service's own headers a page on an allowed origin may read
EXPOSED_HEADERS = [
    "Location",
    "Retry-After",
    "Server-Timing",
    "X-Gabortex-Timings",
    "X-Gabortex-Mesh-Changes",
    "X-Gabortex-Atlas",
]


def split_list(text: str | None) -> list[str]:
    """A comma-separated setting as its stripped, non-empty items."""
    return [item.strip() for item in (text or "").split(",") if item.strip()]


def trusted_hosts(setting: str | None, bound_host: str) -> list[str]:
    """The host patterns a request's Host must match: the setting's, else the bound host
    (any, `*`, when that is a wildcard address); loopback is added by `host_trusted`."""
    listed = [h.lower() for h in split_list(setting)]
    if listed:
        return listed
    bound = bound_host.strip("[]").lower()
    return ["*"] if bound in WILDCARD_BINDS else [bound]


def parse_host(value: str) -> tuple[str, str] | None:
    """(host, netloc) of a Host header value (`name`, `name:port`, `[v6]:port`), lowered;
    None when it is not one."""
    value = value.strip().lower()
    if not value or any(c in value for c in "/?#@ \\"):
        return None
    try:
        parts = urllib.parse.urlsplit("//" + value)
        host, port = parts.hostname, parts.port  # port: ValueError when not a number
    except ValueError:
        return None
    if not host:
        return None
    return host, value if port is not None else value.rstrip(":")


def _loopback(host: str) -> bool:
    if host == "localhost" or host.endswith(".localhost"):
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def host_trusted(host: str, patterns: list[str]) -> bool:
    """Whether `host` (lowered, no port) is loopback or matches one of `patterns`: `*`,
    an exact name, or `*.domain` (any name under it)."""
    if _loopback(host):
        return True
    for pattern in patterns:
        if pattern == "*" or host == pattern:
            return True
        if pattern.startswith("*.") and host.endswith(pattern[1:]):
            return True
    return False


def _origin_netloc(origin: str) -> str | None:
    """The netloc (`host:port`, lowered) of an Origin header value; None for `null` or
    anything that is not scheme://host[:port]."""
    parts = urllib.parse.urlsplit(origin.strip())
    if parts.scheme not in ("http", "https") or not parts.netloc or parts.path:
        return None
    return parts.netloc.lower()


class SameOrigin:
    """ASGI middleware: the Host and cross-site tests above (400 naming `host`, 403 naming
    `origin` or `sec-fetch-site`, problem+json), and path-only redirects.

    hosts : host patterns (`trusted_hosts`); origins : allowed origins, exact
    (`https://app.example.com`) or `*` for any.
    """

    def __init__(self, app, hosts: list[str], origins: list[str]):
        self.app = app
        self.hosts = hosts
        self.origins = {o.rstrip("/").lower() for o in origins}

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        headers = {}
        for name, value in scope.get("headers") or []:
            headers.setdefault(name, []).append(value.decode("latin-1"))
        problem = self._refusal(scope, headers)
        if problem is not None:
            return await send_problem(scope, send, problem)
        netloc = parse_host(headers[b"host"][0])[1] if b"host" in headers else None

        async def relative_redirects(message):
            if message["type"] == "http.response.start" and message["status"] in (307, 308):
                message = {**message, "headers": _path_location(message["headers"], netloc)}
            await send(message)

        await self.app(scope, receive, relative_redirects)

    def _refusal(self, scope, headers: dict[bytes, list[str]]) -> Problem | None:
        hosts = headers.get(b"host", [])
        if len(hosts) > 1:
            return _bad("host", "host: more than one Host header")
        if hosts:
            parsed = parse_host(hosts[0])
            if parsed is None:
                return _bad("host", "host: not a host name or address with an optional port")
            if not host_trusted(parsed[0], self.hosts):
                detail = (
                    f"host: {parsed[0]!r} is not a name this server answers to "
                    "(GABORTEX_TRUSTED_HOSTS lists them)"
                )
                return _bad("host", detail)
        elif scope.get("http_version") != "1.0":
            return _bad("host", "host: missing (HTTP/1.1 requires it)")
        origins = headers.get(b"origin", [])
        if len(origins) > 1:
            return _bad("origin", "origin: more than one Origin header")
        if origins:
            origin = origins[0].strip()
            if "*" in self.origins or origin.rstrip("/").lower() in self.origins:
                return None
            own = parse_host(hosts[0])[1] if hosts else None
            if own is not None and _origin_netloc(origin) == own:
                return None
            detail = (
                f"origin: a page on {origin[:200]!r} may not use this server "
                "(GABORTEX_ALLOWED_ORIGINS lists the origins that may)"
            )
            return _forbidden("origin", detail)
        site = (headers.get(b"sec-fetch-site") or [""])[0].strip().lower()
        if site in ("cross-site", "same-site"):
            mode = (headers.get(b"sec-fetch-mode") or [""])[0].strip().lower()
            if scope.get("method") in ("GET", "HEAD") and mode == "navigate":
                return None
            detail = (
                f"sec-fetch-site: a {site} request from a page that did not say its Origin; "
                "only this server's own pages and GABORTEX_ALLOWED_ORIGINS may use it"
            )
            return _forbidden("sec-fetch-site", detail)
        return None


def _bad(field: str, detail: str) -> Problem:
    return Problem(400, detail, field=field, kind="bad-host", headers={"connection": "close"})


def _forbidden(field: str, detail: str) -> Problem:
    return Problem(403, detail, field=field, kind="cross-site")


def _path_location(headers, netloc: str | None) -> list:
    """`headers` with a Location on this server (`scheme://<netloc>/path`) as its path."""
    out = []
    for name, value in headers:
        if name.lower() == b"location":
            parts = urllib.parse.urlsplit(value.decode("latin-1"))
            if parts.scheme and (netloc is None or parts.netloc.lower() == netloc):
                path = "/" + parts.path.lstrip("/")  # never //host: another server
                value = (path + (f"?{parts.query}" if parts.query else "")).encode("latin-1")
        out.append((name, value))
    return out

"""The middleware every request passes before a route, outside-in (the first sees the
request first and the answer last):

  ServerTiming      `Server-Timing: app;dur=<ms>` on every answer, queue and work included
  RequestMetrics    request counts and latencies by route and status (Prometheus)
  DrainRefusedBody  a body refused before it was read is drained, so that the client
                    reads the answer instead of a reset (outside ApiKeys: a 401 drains too)
  SameOrigin        a Host this server answers to (400), no cross-site page unless its
                    origin is allowed (403); redirects' Location as a path
  CORS              for the allowed origins only (GABORTEX_ALLOWED_ORIGINS): preflights
                    answered before ApiKeys asks them for a key
  HeadAsGet         HEAD answered where GET is: the GET's status and headers, no body
  ApiKeys           bearer keys: 401 without one, per-key concurrency and rate (429)
  BodyTimeout       a body that stalls or trickles below the minimum rate: 408
  BodyLimit         a body over the byte limits: 413 before it is read
  Admission         an evaluation POST takes its queue slot before its body is read (429)
"""

from __future__ import annotations

from starlette.middleware import Middleware
from starlette.middleware.cors import CORSMiddleware

from service.config import Settings
from service.edge import origin
from service.edge.auth import ApiKeys, KeyEntry
from service.edge.connections import BodyTimeout, DrainRefusedBody
from service.edge.head import HeadAsGet
from service.edge.limits import BodyLimit
from service.edge.metrics import Metrics, RequestMetrics
from service.edge.ratelimit import KeyLimits, parse_rate
from service.edge.timing import ServerTiming
from service.work.scheduler import Admission


def middleware(
    settings: Settings, keys: list[KeyEntry], metrics: Metrics, limits: KeyLimits | None = None
) -> list[Middleware]:
    """The stack above, outermost first (as `FastAPI(middleware=...)` takes it); `limits`:
    where per-key rates and counts are kept (`ratelimit.key_limits`)."""
    origins = origin.split_list(settings.allowed_origins)
    cors = []
    if origins:
        cors = [
            Middleware(
                CORSMiddleware,
                allow_origins=origins,
                allow_methods=["GET", "HEAD", "POST", "DELETE"],
                allow_headers=["Authorization", "Content-Type", "Accept", "Range"],
                expose_headers=origin.EXPOSED_HEADERS,
            )
        ]
    return [
        Middleware(ServerTiming),
        Middleware(RequestMetrics, metrics=metrics),
        Middleware(DrainRefusedBody),
        Middleware(
            origin.SameOrigin,
            hosts=origin.trusted_hosts(settings.trusted_hosts, settings.host),
            origins=origins,
        ),
        *cors,
        Middleware(HeadAsGet),
        Middleware(
            ApiKeys,
            entries=keys,
            metrics_key=settings.metrics_key,
            concurrency=settings.key_concurrency,
            rate=parse_rate(settings.key_rate),
            limits=limits,
        ),
        Middleware(
            BodyTimeout, idle_s=settings.body_idle_timeout_s, min_rate=settings.min_body_rate
        ),
        Middleware(
            BodyLimit, max_bytes=settings.max_body_bytes, max_json_bytes=settings.max_json_bytes
        ),
        Middleware(Admission),
    ]

"""`gabortex-server` / `python -m service`: serve the app with uvicorn (127.0.0.1:8000)."""

from __future__ import annotations

import argparse
import logging


def main(argv: list[str] | None = None) -> None:
    import uvicorn

    from service.config import settings

    parser = argparse.ArgumentParser(prog="gabortex-server", description=__doc__)
    parser.add_argument("--host", default=settings.host)
    parser.add_argument("--port", type=int, default=settings.port)
    parser.add_argument("--log-level", default="info")
    args = parser.parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), format="%(levelname)s %(name)s %(message)s")

    from service.edge.connections import protocol_class
    from service.main import create_app

    bound = settings.model_copy(update={"host": args.host, "port": args.port})
    uvicorn.run(
        create_app(bound),
        host=args.host,
        port=args.port,
        log_level=args.log_level,
        http=protocol_class(settings.header_timeout_s, settings.http_protocol),
        limit_concurrency=settings.max_connections,
        timeout_keep_alive=settings.keep_alive_s,
    )


if __name__ == "__main__":
    main()

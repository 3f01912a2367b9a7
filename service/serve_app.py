"""The service as a Ray Serve application: the same FastAPI app on many replicas.

    serve run deploy/ray/serve.yaml          # or: gabortex-serve [--config ...]

Each replica builds the app of `service.main.create_app` from its own `GABORTEX_*`
settings (`@serve.ingress` with a builder, so nothing is pickled but this module's
names) and loads its kernels before it reports itself started, so Ray sends it no request
while it compiles. A replica takes one GPU (`num_gpus=1`) where the cluster has GPUs and
one CPU otherwise; the replica counts (autoscaling: min/max replicas, target ongoing
requests) come from the config file. Jobs must live in Redis (`GABORTEX_JOB_STORE`) when
there is more than one replica: any replica then answers for any job, and a job whose
replica died is reported failed by the next one asked (`service.jobs.redis_store`).

With the memory job store (the default) the application refuses to run more than one
replica, rather than lose jobs to the replica that did not start them: `gabortex-serve`
refuses a config whose replica count (or autoscaling maximum) is above one, `build`
refuses `num_replicas` above one, and a replica started beside another (`serve run` by
hand, autoscaling) fails to start, saying why (`claim_single_replica`). The per-key
limits (rate, requests in flight, event streams) live where the jobs do: in Redis, they
hold for the application as a whole.

Ray's HTTP proxy answers 500 when a replica dies under a request; the service itself
never does, so `retryable_failures` (installed in the proxy by
`RAY_SERVE_HTTP_PROXY_CALLBACK_IMPORT_PATH=service.serve_app.proxy_middlewares`, which
`gabortex-serve` sets) turns such answers into a 503 problem with Retry-After, which
clients retry: every request here is a pure function of its body.

HTTP here is Ray's proxy, not `gabortex-server`'s uvicorn: Ray Serve runs its own uvicorn
in the proxy actor and picks its protocol itself, so `GABORTEX_HTTP_PROTOCOL` and the
protocol classes of `service.edge.connections` (the header deadline, the connection cap
answered 503 problem+json) do not apply; the ASGI middlewares (body deadlines, the drain
of refused bodies, the body limit) run in each replica's app and do. Put the proxy behind
a load balancer that bounds header time and connections.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import pathlib
import sys

from ray import serve

log = logging.getLogger("service")

CONFIG = pathlib.Path(__file__).resolve().parents[1] / "deploy" / "ray" / "serve.yaml"
PROXY_CALLBACK = "service.serve_app.proxy_middlewares"
SINGLE_REPLICA = "gabortex-memory-job-store"  # the named actor the one replica holds
MEMORY_ONLY_ONE = (
    "GABORTEX_JOB_STORE=memory keeps each job in the replica that started it, so a second "
    "replica would answer 404 for it: set GABORTEX_JOB_STORE to a Redis URL "
    "(redis://host:6379/0) to run more than one replica, or run one (num_replicas: 1, "
    "max_replicas: 1)"
)


def claim_single_replica():
    """The named actor that says a memory-store replica is running (it lives and dies
    with the replica that created it); RuntimeError when another replica holds it."""
    import ray

    @ray.remote(num_cpus=0)
    class OnlyReplica:
        def alive(self) -> bool:
            return True

    try:
        handle = OnlyReplica.options(name=SINGLE_REPLICA, namespace="gabortex").remote()
        ray.get(handle.alive.remote())
    except ValueError as exc:  # the name is taken: another replica runs
        raise RuntimeError(f"another replica is running; {MEMORY_ONLY_ONE}") from exc
    return handle


def build_replica_app():
    """The FastAPI app of one replica, its kernels loaded (called in the replica)."""
    from service.config import Settings
    from service.main import create_app, warm_up
    from service.work.scheduler import choose_device

    settings = Settings()
    only = claim_single_replica() if settings.job_store == "memory" else None
    warm_up(choose_device(settings.device))  # no request reaches a replica still compiling
    app = create_app(settings)
    app.state.single_replica = only  # held for the replica's life
    return app


@serve.deployment(
    name="gabortex",
    max_ongoing_requests=16,  # the scheduler's queue depth (GABORTEX_QUEUE_DEPTH) answers 429
    health_check_period_s=2,
    health_check_timeout_s=10,
    graceful_shutdown_timeout_s=20,
)
@serve.ingress(build_replica_app)
class Gabortex:
    """One replica: the app (its routes answered as by `gabortex-server`)."""

    def check_health(self) -> None:
        """Ray's health check: a replica whose kernels failed to load is replaced."""
        from service.deps import runtime_of

        failed = getattr(runtime_of(self.app).scheduler, "failed", None)
        if failed:
            raise RuntimeError(f"kernels failed to load: {failed}")


def replica_options() -> dict:
    """One GPU per replica where the cluster has GPUs, else one CPU (`GABORTEX_RAY_NUM_CPUS`
    overrides: fractions share a small machine's cores)."""
    import ray

    if ray.cluster_resources().get("GPU", 0) >= 1:
        return {"num_gpus": 1, "num_cpus": 1}
    return {"num_cpus": float(os.environ.get("GABORTEX_RAY_NUM_CPUS", "1"))}


def build(args: dict | None = None):
    """The application `serve run` deploys (`service.serve_app:build`). `args` may hold
    `num_replicas` (a fixed count instead of the config's autoscaling)."""
    args = args or {}
    if "num_replicas" in args and int(args["num_replicas"]) > 1 and _memory_store(os.environ):
        raise ValueError(MEMORY_ONLY_ONE)
    options: dict = {"ray_actor_options": replica_options()}
    if "num_replicas" in args:
        options["num_replicas"] = int(args["num_replicas"])
    return Gabortex.options(**options).bind()


# -- the proxy's side ------------------------------------------------------------------------
class retryable_failures:  # noqa: N801 (an ASGI middleware class, named as Starlette's are)
    """ASGI middleware for Ray's HTTP proxy: where Ray gives no answer of its own (a
    replica died under the request: the proxy returns without a response, which uvicorn
    would answer 500) or answers 500, the client gets 503 problem+json with
    `Retry-After: 1`; the service itself never answers 500."""

    def __init__(self, app):
        self.app = app

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        started, replaced = False, False

        async def lost():
            body = _lost_body(scope.get("path", ""))
            headers = [
                (b"content-type", b"application/problem+json"),
                (b"retry-after", b"1"),
                (b"content-length", str(len(body)).encode()),
            ]
            await send({"type": "http.response.start", "status": 503, "headers": headers})
            await send({"type": "http.response.body", "body": body})

        async def relay(message):
            nonlocal started, replaced
            if message["type"] == "http.response.start":
                started = True
                if message["status"] == 500:
                    replaced = True
                    await lost()
                    return
            if not replaced:  # Ray's own 500 body is dropped
                await send(message)

        try:
            await self.app(scope, receive, relay)
        except Exception:
            if started:
                raise
            log.warning("proxy: request to %s failed in Ray; answered 503", scope.get("path"))
            await lost()
            return
        if not started:
            await lost()


def _lost_body(path: str) -> bytes:
    from service.problems import PROBLEM_BASE

    return json.dumps(
        {
            "type": PROBLEM_BASE + "replica-lost",
            "title": "Service Unavailable",
            "status": 503,
            "detail": "the replica serving this request stopped; retry",
            "instance": path,
        }
    ).encode()


def proxy_middlewares():
    """What `RAY_SERVE_HTTP_PROXY_CALLBACK_IMPORT_PATH` names: the proxy's middleware."""
    from starlette.middleware import Middleware

    return [Middleware(retryable_failures)]


def _memory_store(env: dict) -> bool:
    return env.get("GABORTEX_JOB_STORE", "memory").strip() == "memory"


def check_config(path: str, env: dict) -> None:
    """SystemExit, saying why, for a config that would run more than one replica of the
    application with the memory job store (`env`: the shell's, under the config's
    `runtime_env.env_vars`)."""
    import yaml

    config = yaml.safe_load(pathlib.Path(path).read_text()) or {}
    for app in config.get("applications") or []:
        app_env = {**env, **((app.get("runtime_env") or {}).get("env_vars") or {})}
        if not _memory_store(app_env):
            continue
        for deployment in app.get("deployments") or []:
            scaling = deployment.get("autoscaling_config") or {}
            most = max(
                int(deployment.get("num_replicas") or 1), int(scaling.get("max_replicas") or 1)
            )
            if most > 1:
                sys.exit(f"gabortex-serve: {path}: up to {most} replicas; {MEMORY_ONLY_ONE}")


def main(argv: list[str] | None = None) -> None:
    """`gabortex-serve`: `serve run` of the config file with the proxy's middleware."""
    parser = argparse.ArgumentParser(prog="gabortex-serve", description=__doc__.split("\n")[0])
    parser.add_argument("--config", default=str(CONFIG), help="Serve config file (YAML)")
    args, rest = parser.parse_known_args(argv)
    check_config(args.config, dict(os.environ))
    os.environ.setdefault("RAY_SERVE_HTTP_PROXY_CALLBACK_IMPORT_PATH", PROXY_CALLBACK)
    serve_cli = pathlib.Path(sys.executable).with_name("serve")
    os.execv(serve_cli, [str(serve_cli), "run", args.config, *rest])


if __name__ == "__main__":
    main()

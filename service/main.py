"""The app factory: settings, scheduler, kernels loaded once at start-up, routers, errors.

`create_app()` returns a FastAPI app whose lifespan resolves the device, then compiles and
loads the Warp kernels in a worker thread and runs one warm evaluation per mode; `/readyz`
answers 503 until that is done, and evaluation requests wait for it (within
`startup_timeout_s`). The event loop is never blocked by kernel work.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging

import numpy as np
from fastapi import FastAPI

import warp_kernels
from service import __version__, openapi, problems, ui
from service.bodies.buffers import BodyBuffers
from service.config import Settings
from service.config import settings as default_settings
from service.edge import auth
from service.edge.metrics import Metrics
from service.edge.ratelimit import key_limits, parse_rate
from service.edge.stack import middleware
from service.jobs import make_job_store
from service.meshstore import make_mesh_store
from service.meshstore.decoded import DecodedMeshes
from service.routes import bakes, health, jobs, meshes, noise, renders, spectrum, texture
from service.work import noise_build
from service.work.decoding import Decoder
from service.work.scheduler import Scheduler, choose_device
from warp_kernels import bake, gabor, perlin, wavelet
from warp_kernels import render as render_stages

log = logging.getLogger("service")


def warm_up(device: str) -> None:
    """Load every kernel module for `device` (noise families, ray casting, baking) and
    evaluate each Gabor mode once, filtered and not, so that no request compiles anything."""
    for module in (gabor, perlin, wavelet, render_stages, bake):
        module.load(device)
    rng = np.random.default_rng(0)
    g = warp_kernels.GaborNoise()
    for mode, dim in (("planar", 2), ("solid", 3), ("surface", 3)):
        p = rng.uniform(-1.0, 1.0, (64, dim))
        nrm = np.tile([0.0, 0.0, 1.0], (64, 1)) if mode == "surface" else None
        fp = np.tile(0.01 * np.eye(dim)[:, :2], (64, 1, 1))
        for footprint in (None, fp):
            g.evaluate(p, normals=nrm, footprint=footprint, mode=mode, device=device)


def create_app(settings: Settings | None = None) -> FastAPI:
    """A gabortex service app; `settings` defaults to the environment's (`GABORTEX_*`)."""
    settings = settings or default_settings
    metrics = Metrics()
    keys = auth.load_entries(settings.api_keys, settings.api_keys_file)
    limits = key_limits(
        settings.job_store, parse_rate(settings.key_rate), settings.job_store_prefix
    )

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI):
        device = choose_device(settings.device)
        scheduler = Scheduler(
            settings.queue_depth,
            settings.workers,
            settings.request_timeout_s,
            settings.startup_timeout_s,
            key_slots=settings.key_slots_for(),
            job_workers=settings.job_workers,
        )
        app.state.device = device
        app.state.chunk = settings.chunk_for(device)
        app.state.scheduler = scheduler
        metrics.device.labels(device).set(1)
        metrics.queue_limit.set(settings.queue_depth)
        metrics.queue_depth.set_function(lambda: scheduler.admitted)
        if keys:
            log.info("API keys: %d configured; /v1/* needs a bearer key", len(keys))
        else:
            log.warning("no API keys configured: the service is open to every client")
        log.info("gabortex %s on %s: loading kernels", __version__, device)
        startup = asyncio.create_task(scheduler.run_startup(lambda: warm_up(device)))
        startup.add_done_callback(lambda t: metrics.ready.set(0 if t.exception() else 1))
        try:
            yield
        finally:
            if not startup.done():
                startup.cancel()
            app.state.jobs.cancel_all()
            scheduler.shutdown()
            app.state.decoder.shutdown()

    app = FastAPI(
        title="gabortex",
        version=__version__,
        summary="Filtered solid Gabor noise (Lagae & Drettakis 2011) as a service.",
        description=(
            "Noise values at points and mesh vertices, planar textures, analytic spectra, "
            "renders and baked textures of uploaded meshes (long ones as jobs); meshes "
            "stored once (/v1/meshes) and named by id. "
            "Errors are RFC 9457 problem+json bodies naming the field. HEAD is answered "
            "wherever GET is; a method a path does not name is a 405 with Allow "
            "(components/responses/MethodNotAllowed). Noise types available "
            "on this build: " + ", ".join(noise_build.available_types()) + "."
        ),
        lifespan=lifespan,
        middleware=middleware(settings, keys, metrics, limits),
    )

    openapi.install(app)
    app.state.settings = settings
    app.state.metrics = metrics
    app.state.auth_mode = "keys" if keys else "open"
    app.state.key_limits = limits
    app.state.jobs = make_job_store(settings)
    app.state.decoder = Decoder(settings.decode_workers, settings.decode_seconds())
    app.state.meshes = make_mesh_store(settings, app.state.jobs)
    app.state.decoded = DecodedMeshes(settings.mesh_cache_entries, settings.mesh_cache_bytes)
    app.state.body_buffers = BodyBuffers(settings.body_buffer_bytes)
    problems.install(app)
    routers = (noise, texture, spectrum, renders, bakes, meshes, jobs, health)
    for router in (r.router for r in routers):
        app.include_router(router)
    ui.install(app, __version__)
    return app

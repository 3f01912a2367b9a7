"""What a route takes from the app, typed: one `Runtime` (settings, scheduler, device,
chunk, metrics, jobs, the mesh decoder, the stored meshes), and the caller's key. Routes
and the work they call ask for these by annotation (`st: RuntimeDep`); none of them reads
`app.state`, and routers never import each other."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, FastAPI, Request

from service.bodies.buffers import BodyBuffers
from service.config import Settings
from service.edge.auth import principal_of
from service.edge.metrics import Metrics
from service.jobs.runner import JobStore
from service.meshstore import MeshStore
from service.meshstore.decoded import DecodedMeshes
from service.work import cost, evaluate
from service.work.decoding import Decoder
from service.work.scheduler import Scheduler


@dataclass(frozen=True)
class Runtime:
    """Everything the routes use of the app. `device` is the Warp device the kernels run
    on (`cpu`, `cuda:0`), chosen at start-up; `chunk` the points per evaluation chunk on
    it (`Settings.chunk_for`)."""

    settings: Settings
    scheduler: Scheduler
    device: str
    chunk: int
    metrics: Metrics
    jobs: JobStore
    auth_mode: str  # "keys" or "open"
    decoder: Decoder  # mesh uploads are decoded in its pool (`Decoder.run`)
    meshes: MeshStore  # stored meshes (POST /v1/meshes)
    decoded: DecodedMeshes  # stored meshes this process holds decoded, for renders
    body_buffers: BodyBuffers  # large body buffers kept between requests

    def plan(self, noise, n: int, fetch, *, mode, output, cancel, field, what, rows=None) -> int:
        """The chunk size for a request's n points of `fetch` on this server's device,
        planned against its work budget (413 naming `field`, counting `what`, over it;
        `cost.plan_chunks`). rows : the first rows of `fetch` there are yet (None: all)."""
        work = cost.Workload(noise, n, fetch, mode, self.device, field, what, cancel, output, rows)
        return cost.plan_chunks(work, max_chunk=self.chunk, budget_s=self.settings.budget_s())

    def evaluate(self, noise, n: int, fetch, *, mode, output, cancel, field, what, chunk=None):
        """A request's `output` at n points of `fetch` on this server's device, in chunks
        planned against its work budget (`plan`; chunk : planned already). Called in the
        worker (`scheduler.submit`): the plan times the noise there."""
        if chunk is None:
            chunk = self.plan(
                noise, n, fetch, mode=mode, output=output, cancel=cancel, field=field, what=what
            )
        return evaluate.evaluate(
            noise,
            n,
            fetch,
            mode=mode,
            device=self.device,
            chunk=chunk,
            cancel=cancel,
            output=output,
        )


def runtime_of(app: FastAPI) -> Runtime:
    """The app's `Runtime`, once its lifespan has started (what `main.create_app` sets)."""
    s = app.state
    return Runtime(
        settings=s.settings,
        scheduler=s.scheduler,
        device=s.device,
        chunk=s.chunk,
        metrics=s.metrics,
        jobs=s.jobs,
        auth_mode=s.auth_mode,
        decoder=s.decoder,
        meshes=s.meshes,
        decoded=s.decoded,
        body_buffers=s.body_buffers,
    )


async def get_runtime(request: Request) -> Runtime:
    # async: a plain def dependency would cost every request a hop to the thread pool
    return runtime_of(request.app)


async def get_jobs(request: Request) -> JobStore:
    return request.app.state.jobs


async def get_owner(request: Request) -> str:
    """The API key's principal (open mode: `OPEN`): whose jobs a request may see."""
    return principal_of(request)


RuntimeDep = Annotated[Runtime, Depends(get_runtime)]
JobsDep = Annotated[JobStore, Depends(get_jobs)]
OwnerDep = Annotated[str, Depends(get_owner)]

"""Service settings: one pydantic-settings class, read from `GABORTEX_*` environment variables.

Every limit the service enforces lives here so that `/v1/info` can show them and an operator
can change them without code: `GABORTEX_MAX_POINTS=1000000 gabortex-server`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from service.edge.ratelimit import parse_rate

MiB = 1024 * 1024


class Settings(BaseSettings):
    """Limits, scheduling and device for one service process."""

    model_config = SettingsConfigDict(env_prefix="GABORTEX_", extra="ignore")

    host: str = "127.0.0.1"
    port: int = Field(8000, ge=0, le=65535)
    device: str | None = Field(
        None, description="Warp device ('cpu', 'cuda:0'); unset: CUDA when present, else CPU."
    )

    # API keys (service/auth.py): none configured = open to anyone who can connect
    api_keys: str | None = Field(
        None, description="Comma-separated API keys (or salted hashes, see service.edge.auth)."
    )
    api_keys_file: Path | None = Field(
        None, description="A file of API keys or their salted hashes, one per line."
    )
    metrics_key: str | None = Field(None, description="Bearer key /metrics needs; unset: open.")
    # web pages (service/edge/origin.py)
    trusted_hosts: str | None = Field(
        None,
        description="Comma-separated host names a request's Host may name (exact, "
        "*.example.com, or * for any); loopback and localhost always. Unset: the bound "
        "host, or any when bound to a wildcard address (0.0.0.0, ::). Others: 400.",
    )
    allowed_origins: str | None = Field(
        None,
        description="Comma-separated origins (https://app.example.com, or *) whose pages "
        "may call this server (with CORS); other cross-site requests (Origin, "
        "Sec-Fetch-Site) are a 403. The server's own pages (/ui/) are always allowed.",
    )
    key_concurrency: int = Field(
        8, ge=1, description="POST requests in flight per API key (429 beyond)."
    )
    key_rate: str = Field(
        "600/minute",
        description="Requests per API key (every /v1 request): N/second, N/minute or "
        "N/hour, a token bucket of N (429 with Retry-After beyond); 'off' disables it. "
        "Counted in Redis when the job store is Redis (every process shares one budget).",
    )
    # each key's share of what every key shares (429 with Retry-After beyond); open mode
    # (no keys) has one key, whose share is the whole
    key_queue_slots: int | None = Field(
        None,
        ge=1,
        description="Places in the evaluation queue one API key may hold, bodies still "
        "arriving included; unset: a quarter of queue_depth (at least 1).",
    )
    key_jobs: int | None = Field(
        None,
        ge=1,
        description="Jobs one API key may hold, finished results included; unset: a "
        "quarter of max_jobs (at least 1).",
    )
    key_active_jobs: int = Field(
        4, ge=1, description="Jobs one API key may have queued or running at once."
    )
    key_event_streams: int = Field(
        4,
        ge=1,
        description="Job event streams (/v1/jobs/{id}/events) one API key may hold open "
        "at once; counted in Redis when the job store is Redis.",
    )

    # request size limits (413 beyond them)
    max_body_bytes: int = Field(256 * MiB, ge=1024)
    max_json_bytes: int = Field(
        2 * MiB,
        ge=1024,
        description="Every JSON body or part (parsed into Python lists, ~40x its size in "
        "memory, by a parser that holds the GIL: ~0.1 s per MiB): large arrays go as .npy "
        "parts.",
    )
    max_points: int = Field(8_000_000, ge=1)
    max_vertices: int = Field(4_000_000, ge=1)
    max_faces: int = Field(8_000_000, ge=1)
    max_polygon_corners: int = Field(
        1024,
        ge=4,
        description="Corners of one polygon of an uploaded mesh (422 naming mesh beyond): "
        "a polygon's triangulation costs grow faster than its corners.",
    )
    max_mesh_objects: int = Field(
        4096,
        ge=1,
        description="Objects of one uploaded mesh (OBJ objects with faces, glTF meshes "
        "placed); a glTF's JSON may hold 16 JSON objects per object (422 beyond).",
    )
    max_image_pixels: int = Field(4096 * 4096, ge=1)
    max_spectrum_size: int = Field(256, ge=3)  # per side; the analytic grid is slow
    # parameter limits (422 beyond them)
    max_impulses: float = Field(64.0, gt=0.0)
    max_octaves: int = Field(8, ge=1, le=16)
    max_render_samples: int = Field(
        256 * MiB, ge=1, description="Render pixels x spp per request (413 beyond)."
    )

    # jobs: renders and bakes above these sizes, or whose estimated work is long (or with
    # "async": true) answer 202 + a job; the others are answered at once
    async_samples: int | None = Field(
        None,
        ge=1,
        description="Render pixels x spp above which a render is a job; unset: 4194304 on "
        "the CPU, 16777216 on CUDA.",
    )
    async_faces: int | None = Field(
        None,
        ge=1,
        description="Mesh faces above which a render or bake is a job; unset: 1000000, "
        "except renders on CUDA (no face threshold: their BVH build and ray cast take "
        "milliseconds there; a bake's UV unwrap is host work on every device).",
    )
    async_work_s: float = Field(
        10.0,
        gt=0.0,
        description="Estimated seconds of noise evaluation (the cost probe's) above which "
        "a render or bake is a job.",
    )
    async_texels: int = Field(
        4_194_304, ge=1, description="Bake texels (resolution^2) above which a bake is a job."
    )
    max_jobs: int = Field(64, ge=1, description="Jobs held at once, results included (429).")
    max_job_bytes: int = Field(
        1024 * MiB, ge=1, description="Bytes of finished job results held at once (429 beyond)."
    )
    job_ttl_s: float = Field(
        600.0, gt=0.0, description="Seconds a finished job's result is kept unless fetched."
    )
    job_timeout_s: float = Field(3600.0, gt=0.0, description="Time limit of one job's work.")
    job_store: str = Field(
        "memory",
        pattern=r"^(memory|rediss?://.+|unix://.+)$",
        description="Where jobs live: 'memory' (this process) or a Redis URL "
        "(redis://host:6379/0), shared by every process that names it (service.jobs.redis_store).",
    )
    job_store_prefix: str = Field(
        "gabortex", min_length=1, description="Prefix of the job store's Redis keys."
    )
    job_lease_s: float = Field(
        10.0,
        gt=0.0,
        description="Seconds a job of the Redis store outlives its process's last sign of "
        "life; then any process reports it failed (503 replica-lost).",
    )
    # stored meshes (POST /v1/meshes): uploaded once, rendered, baked and evaluated by id
    mesh_ttl_s: float = Field(
        3600.0,
        gt=0.0,
        description="Seconds a stored mesh lives after its upload or its last use, unless "
        "its upload asks for another `ttl_s` (up to mesh_max_ttl_s).",
    )
    mesh_max_ttl_s: float = Field(
        86400.0, gt=0.0, description="The longest `ttl_s` a mesh upload may ask for (422)."
    )
    key_meshes: int = Field(
        16, ge=1, description="Stored meshes one API key may hold at once (429 beyond)."
    )
    key_mesh_bytes: int | None = Field(
        None,
        ge=1,
        description="Bytes of stored mesh files one API key may hold at once (429 beyond; "
        "413 for one file larger than it); unset: a quarter of max_mesh_bytes.",
    )
    max_mesh_bytes: int = Field(
        1024 * MiB,
        ge=1,
        description="Bytes of stored mesh files held at once, every key's (429 beyond); "
        "counted in Redis when the job store is Redis.",
    )
    mesh_cache_entries: int = Field(
        4,
        ge=0,
        description="Stored meshes this process keeps decoded, checked and on its device "
        "(with their BVH) for renders, the most recently used first; 0: decode each time.",
    )
    mesh_cache_bytes: int = Field(
        1024 * MiB,
        ge=1,
        description="Bytes of host and device arrays (and BVHs, estimated) those decoded "
        "meshes may hold in all; a larger mesh is decoded for each render.",
    )
    render_tile_pixels: int | None = Field(
        None,
        ge=1,
        description="Pixels per render tile (progress and cancellation step); unset: 65536 "
        "on the CPU, the whole image on CUDA.",
    )

    # slow clients (service/connections.py)
    header_timeout_s: float = Field(
        10.0, gt=0.0, description="Seconds a request's headers may take to arrive (408)."
    )
    body_idle_timeout_s: float = Field(
        10.0, gt=0.0, description="Seconds a request body may go without data (408)."
    )
    min_body_rate: float = Field(
        16384.0, ge=0.0, description="Bytes/s a body must average after its first idle span."
    )
    max_connections: int = Field(
        256, ge=1, description="Connections served at once; beyond them 503 problem+json."
    )
    keep_alive_s: float = Field(
        5.0, gt=0.0, description="Idle seconds a kept-alive connection lives."
    )
    http_protocol: Literal["auto", "httptools", "h11"] = Field(
        "auto",
        description="uvicorn's HTTP/1.1 parser: 'httptools' (C, receives bodies faster), "
        "'h11' (pure Python); 'auto': httptools where installed.",
    )

    # scheduling
    queue_depth: int = Field(16, ge=1, description="Requests admitted at once (429 beyond).")
    workers: int = Field(
        1, ge=1, description="Evaluations of requests answered at once run at the same time."
    )
    job_workers: int = Field(
        1,
        ge=1,
        description="Jobs run at the same time, on threads of their own: jobs never take "
        "the workers that answer requests; turns go fairly between keys.",
    )
    request_timeout_s: float = Field(120.0, gt=0.0)
    work_budget_s: float | None = Field(
        None,
        gt=0.0,
        description="Estimated evaluation seconds above which a points, mesh or texture "
        "request is refused (413) before it starts; unset: the request time limit.",
    )
    decode_workers: int = Field(
        2,
        ge=1,
        description="Mesh uploads decoded at once, in threads of their own (others wait "
        "for one), so that decoding never holds up other requests' threads.",
    )
    decode_timeout_s: float | None = Field(
        None,
        gt=0.0,
        description="Seconds one mesh upload's decoding may take (503 beyond; it stops "
        "then, and when its client leaves); unset: the request time limit "
        "(request_timeout_s).",
    )
    startup_timeout_s: float = Field(600.0, gt=0.0)
    chunk_points: int | None = Field(
        None,
        ge=1,
        description="Points per evaluation chunk; unset: 262144 on the CPU, 4194304 on CUDA "
        "(one launch per chunk there, so bigger chunks keep the GPU busy).",
    )
    body_buffer_bytes: int = Field(
        256 * MiB,
        ge=0,
        description="Bytes of buffers for raw .npy points bodies of 8 MiB or more kept "
        "between requests: a new buffer's pages are mapped and zeroed when the body first "
        "touches them, which costs more than the copy into them; 0: none kept.",
    )
    part_points: int = Field(
        1_048_576,
        ge=0,
        description="A raw .npy body of POST /v1/noise/points with more points than this "
        "is evaluated in parts of this many while the rest of it arrives (its receipt and "
        "its evaluation overlap); 0: every body is read to its end first; else at least "
        "1024 (smaller parts cost more in hand-offs than they overlap).",
    )

    @field_validator("part_points")
    @classmethod
    def _check_part(cls, value: int) -> int:
        if 0 < value < 1024:
            raise ValueError("part_points: 0 (off) or at least 1024")
        return value

    @field_validator("key_rate")
    @classmethod
    def _check_rate(cls, value: str) -> str:
        parse_rate(value)  # ValueError: the setting is refused at start-up
        return value

    def key_slots_for(self) -> int:
        """Places in the queue one key may hold."""
        return self.key_queue_slots or max(1, self.queue_depth // 4)

    def key_jobs_for(self) -> int:
        """Jobs one key may hold."""
        return self.key_jobs or max(1, self.max_jobs // 4)

    def key_mesh_bytes_for(self) -> int:
        """Bytes of stored meshes one key may hold."""
        return self.key_mesh_bytes or max(1, self.max_mesh_bytes // 4)

    def chunk_for(self, device: str) -> int:
        """Points per chunk on `device`: bounded memory, yet launches big enough to pay."""
        if self.chunk_points is not None:
            return self.chunk_points
        return 262_144 if device.startswith("cpu") else 4_194_304

    def tile_for(self, device: str) -> int | None:
        """Render tile in pixels on `device` (None: one tile)."""
        if self.render_tile_pixels is not None:
            return self.render_tile_pixels
        return 65_536 if device.startswith("cpu") else None

    def async_samples_for(self, device: str) -> int:
        """Render samples above which a render on `device` is a job."""
        if self.async_samples is not None:
            return self.async_samples
        return 4_194_304 if device.startswith("cpu") else 16_777_216

    def async_faces_for(self, device: str, kind: str = "render") -> int | None:
        """Mesh faces above which a `kind` ("render", "bake") on `device` is a job (None:
        no face threshold). On CUDA a render of the largest mesh accepted (`max_faces`)
        builds its BVH and casts its rays in milliseconds: answered at once, the cost
        probe's estimate still making long noise work a job; on the CPU the BVH build of
        a million faces takes about a second."""
        if self.async_faces is not None:
            return self.async_faces
        if kind == "render" and not device.startswith("cpu"):
            return None
        return 1_000_000

    def work_limits(self, as_job: bool) -> tuple[float, float | None]:
        """(the seconds of estimated work beyond which a render or bake is refused, 413;
        the seconds beyond which one not yet a job becomes one, or None).

        A job may run `job_timeout_s`. Work that is not a job yet becomes one when the
        cost probe finds it longer than `async_work_s` or than the budget of an answer at
        once (`budget_s`), so it is refused only beyond what a job may run: the same
        request with `async: true` would be taken, and long work is what jobs are for."""
        if as_job:
            return self.job_timeout_s, None
        return max(self.budget_s(), self.job_timeout_s), min(self.async_work_s, self.budget_s())

    def decode_seconds(self) -> float:
        """Seconds a mesh upload's decoding may take (503 beyond)."""
        if self.decode_timeout_s is None:
            return self.request_timeout_s
        return self.decode_timeout_s

    def budget_s(self) -> float:
        """Estimated seconds of evaluation a request may cost (413 beyond, up front)."""
        return self.request_timeout_s if self.work_budget_s is None else self.work_budget_s

    def limits(self) -> dict:
        """The limits as shown by `/v1/info`."""
        keys = (
            "max_body_bytes",
            "max_json_bytes",
            "max_points",
            "max_vertices",
            "max_faces",
            "max_polygon_corners",
            "max_mesh_objects",
            "max_image_pixels",
            "max_spectrum_size",
            "max_impulses",
            "max_octaves",
            "max_render_samples",
            "async_samples",
            "async_faces",
            "async_texels",
            "async_work_s",
            "max_jobs",
            "max_job_bytes",
            "job_ttl_s",
            "job_timeout_s",
            "queue_depth",
            "workers",
            "decode_workers",
            "decode_timeout_s",
            "request_timeout_s",
            "work_budget_s",
            "chunk_points",
            "part_points",
            "body_buffer_bytes",
            "key_concurrency",
            "key_rate",
            "key_queue_slots",
            "key_jobs",
            "key_active_jobs",
            "key_event_streams",
            "job_workers",
            "mesh_ttl_s",
            "mesh_max_ttl_s",
            "key_meshes",
            "key_mesh_bytes",
            "max_mesh_bytes",
            "mesh_cache_entries",
            "mesh_cache_bytes",
        )
        return {k: getattr(self, k) for k in keys}


settings = Settings()

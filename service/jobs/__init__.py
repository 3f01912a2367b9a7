"""Jobs: long requests run in the background, their records in memory or in Redis.

`runner.JobStore` runs them (submission, progress, cancellation, errors, events);
`memory.MemoryJobStore` and `redis_store.RedisJobStore` keep the records.
"""

from __future__ import annotations

from service.jobs.runner import JobStore


def make_job_store(settings) -> JobStore:
    """The store `settings.job_store` names: `memory` or a `redis://` / `rediss://` URL."""
    url = settings.job_store
    if url == "memory":
        from service.jobs.memory import MemoryJobStore

        return MemoryJobStore(
            settings.max_jobs,
            settings.job_ttl_s,
            settings.job_timeout_s,
            max_bytes=settings.max_job_bytes,
            key_jobs=settings.key_jobs_for(),
            key_active_jobs=settings.key_active_jobs,
        )
    from service.jobs.redis_store import RedisJobStore

    return RedisJobStore(
        url,
        settings.max_jobs,
        settings.job_ttl_s,
        settings.job_timeout_s,
        max_bytes=settings.max_job_bytes,
        prefix=settings.job_store_prefix,
        lease_s=settings.job_lease_s,
        key_jobs=settings.key_jobs_for(),
        key_active_jobs=settings.key_active_jobs,
    )

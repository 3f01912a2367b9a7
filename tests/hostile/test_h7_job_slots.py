"""Issue item 7: job slots. Held results are bounded in bytes as well as in number, an
expired job frees its slot at once, and a full store's Retry-After is the next expiry."""

from __future__ import annotations

import json
import time

import httpx
import pytest
import trimesh
from hostile_helpers import KEY_A, Probe, auth, record
from server_process import Server

TTL_S = 3.0
MESH = trimesh.creation.icosphere(2).export(file_type="ply")


@pytest.fixture(scope="module")
def jobs_server():
    srv = Server(
        {
            "GABORTEX_API_KEYS": KEY_A,
            "GABORTEX_MAX_JOBS": "4",
            "GABORTEX_KEY_JOBS": "4",  # one key may fill the store: its bounds are the case
            "GABORTEX_MAX_JOB_BYTES": str(256 * 1024),
            "GABORTEX_JOB_TTL_S": str(TTL_S),
        }
    )
    try:
        srv.wait_ready()
        yield srv
    finally:
        srv.stop()


def start(c: httpx.Client, width: int = 8, fmt: str = "png") -> httpx.Response:
    params = {"camera": {"width": width, "height": width}, "format": fmt, "async": True}
    return c.post(
        "/v1/render", files={"mesh": ("b.ply", MESH)}, data={"params": json.dumps(params)}
    )


def wait_done(c: httpx.Client, job: str) -> dict:
    with c.stream("GET", f"/v1/jobs/{job}/events") as events:
        for line in events.iter_lines():
            if line.startswith("event: done"):
                break
    return c.get(f"/v1/jobs/{job}").json()


def test_expired_jobs_free_their_slots_at_once(jobs_server):
    with Probe(jobs_server, "item 7: 4 unfetched jobs, then their expiry") as probe:
        with httpx.Client(base_url=jobs_server.url, timeout=60, headers=auth(KEY_A)) as c:
            ids = []
            for _ in range(4):
                r = start(c)
                assert r.status_code == 202, r.text
                ids.append(r.json()["id"])
            finals = [wait_done(c, j) for j in ids]
            assert all(f["state"] == "done" for f in finals)
            r = start(c)
            assert r.status_code == 429, r.text
            first_expiry = min(f["expires"] for f in finals)
            retry = int(r.headers["retry-after"])
            assert 1 <= retry <= TTL_S + 1
            assert retry >= first_expiry - time.time() - 1  # the next expiry, not a guess
            time.sleep(max(0.0, first_expiry - time.time()) + 0.2)
            t0 = time.perf_counter()
            r = start(c)  # the expired result's slot is free now, not a TTL later
            assert r.status_code == 202, r.text
            record(
                "item 7: expired slot",
                "time from expiry to a new job",
                f"{time.perf_counter() - t0:.2f} s",
            )
            expired = [j for j, f in zip(ids, finals, strict=True) if f["expires"] == first_expiry]
            for job in expired:
                assert c.get(f"/v1/jobs/{job}").json()["state"] == "expired"
                assert c.get(f"/v1/jobs/{job}/result").status_code == 410
            c.delete(f"/v1/jobs/{r.json()['id']}")
            for job in ids:
                c.delete(f"/v1/jobs/{job}")
    assert probe.health_failures == 0


def test_held_results_are_bounded_in_bytes(jobs_server):
    """EXR renders of 160 x 160 (about 0.5 MB each) against a 256 KiB bound: the second
    job is refused while the first result is held, and accepted once it is fetched."""
    with Probe(jobs_server, "item 7: EXR results against a 256 KiB bound") as probe:
        with httpx.Client(base_url=jobs_server.url, timeout=60, headers=auth(KEY_A)) as c:
            r = start(c, 160, "exr")
            assert r.status_code == 202, r.text
            job = r.json()["id"]
            assert wait_done(c, job)["state"] == "done"
            r = start(c, 160, "exr")
            assert r.status_code == 429, r.text
            assert "bytes" in r.json()["detail"]
            assert 1 <= int(r.headers["retry-after"]) <= TTL_S + 1
            record("item 7: byte bound", "refusal", r.json()["detail"].split(";")[0])
            result = c.get(f"/v1/jobs/{job}/result")
            assert result.status_code == 200 and len(result.content) > 256 * 1024
            r = start(c, 160, "exr")
            assert r.status_code == 202, r.text
            c.delete(f"/v1/jobs/{r.json()['id']}")
    assert probe.health_failures == 0

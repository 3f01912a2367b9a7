"""Issue item 9: the OpenAPI document is true. A bounded schemathesis run (every check,
every phase, a fixed seed) against a live server: no server errors, every status
documented, content types, response bodies and headers as documented, schema-violating
requests rejected, `Allow` on a 405 naming every method of the path.

One check is widened, with reason: a request the schema accepts may still be refused by
what a schema cannot say (mesh and .npy bytes that are not a mesh or an array, cross-field
rules such as extent u1 > u0, this server's configured limits and work budget), so for
`positive_data_acceptance` 413, 415 and 422 problem answers count as accepted too.
"""

from __future__ import annotations

import pathlib
import subprocess
import sys
import time

import httpx
from hostile_helpers import KEY_A, record

CONFIG = """
[checks.positive_data_acceptance]
expected-statuses = ["2XX", 401, 404, 409, 410, 413, 415, 422, 429]
"""


def test_schemathesis_finds_nothing(server, tmp_path):
    config = tmp_path / "schemathesis.toml"
    config.write_text(CONFIG)
    cli = pathlib.Path(sys.executable).with_name("schemathesis")
    t0 = time.perf_counter()
    run = subprocess.run(
        [
            str(cli),
            "--config-file",
            str(config),
            "run",
            f"{server.url}/openapi.json",
            "--checks",
            "all",
            "--max-examples",
            "8",
            "--seed",
            "1",
            "--header",
            f"Authorization: Bearer {KEY_A}",
            "--no-color",
        ],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
    )
    record(
        "item 9: schemathesis (8 examples per operation)",
        "time",
        f"{time.perf_counter() - t0:.1f} s",
    )
    summary = [line for line in run.stdout.splitlines() if "generated" in line or "ST" in line]
    record("item 9: schemathesis (8 examples per operation)", "summary", " / ".join(summary[-3:]))
    assert run.returncode == 0, run.stdout[-6000:] + run.stderr[-2000:]


def test_allow_on_405_lists_every_method_of_the_path(server, a):
    with httpx.Client(base_url=server.url, timeout=30, headers=a) as c:
        r = c.put("/v1/jobs/abc")
        assert r.status_code == 405
        # HEAD too: answered wherever GET is (service.edge.head)
        assert set(r.headers["allow"].split(", ")) == {"GET", "HEAD", "DELETE"}
        r = c.get("/v1/render")
        assert r.status_code == 405 and r.headers["allow"] == "POST"

"""`gabortex job show|wait|result|cancel <id>` takes any job id, one that starts with '-'
included (as a bare word or after `--`), with options before or after it."""

from __future__ import annotations

import json

import gabortex_client as gc
import httpx
import pytest
from gabortex_client import _cli

PNG = b"\x89PNG\r\n\x1a\nfake"
IDS = ["-Xq3_abcDEF12", "--7aZ", "plain-id_0"]


def service(job_id: str, seen: list):
    def handler(request: httpx.Request):
        seen.append((request.method, request.url.path))
        status = {
            "id": job_id,
            "kind": "render",
            "state": "done",
            "progress": {"done": 1, "total": 1},
        }
        if request.url.path.endswith("/events"):
            text = f"event: done\ndata: {json.dumps(status)}\n\n"
            return httpx.Response(200, text=text, headers={"content-type": "text/event-stream"})
        if request.url.path.endswith("/result"):
            return httpx.Response(200, content=PNG, headers={"content-type": "image/png"})
        if request.method == "DELETE":
            status = {**status, "state": "cancelled"}
        return httpx.Response(200, json=status)

    return gc.Client("http://gt.test", transport=httpx.MockTransport(handler))


@pytest.mark.parametrize("job_id", IDS)
@pytest.mark.parametrize("action", ["show", "wait", "result", "cancel"])
@pytest.mark.parametrize("form", ["id-first", "options-first", "dashdash"])
def test_any_job_id_reaches_the_service(job_id, action, form, tmp_path, capsys):
    seen = []
    out = ["-o", str(tmp_path / "r.png")]
    argv = {
        "id-first": ["--json", "job", action, job_id, *out],
        "options-first": ["--json", "job", action, *out, job_id],
        "dashdash": ["--json", "job", action, *out, "--", job_id],
    }[form]
    code = _cli.main(argv, client=service(job_id, seen))
    assert code == 0, capsys.readouterr()
    assert seen and all(path.startswith(f"/v1/jobs/{job_id}") for _, path in seen), seen
    if action == "cancel":
        assert seen == [("DELETE", f"/v1/jobs/{job_id}")]

"""Job ids are safe on a command line: none starts with '-' (which `token_urlsafe` alone
gives about one id in 64), so `gabortex job wait <id>` never reads one as an option."""

from __future__ import annotations

import json
import secrets

from svc_helpers import app_client

RENDER = {"noise": {"frequency": 3.0}, "camera": {"width": 8, "height": 8}, "async": True}
QUAD = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"


def test_no_job_id_starts_with_a_dash(monkeypatch):
    real = secrets.token_urlsafe
    draws = []

    def leading_dashes(n=None):
        # the draws random ids can be: every other one starts with '-'
        token = real(n)
        draws.append(token)
        return "-" + token[1:] if len(draws) % 2 else token

    monkeypatch.setattr(secrets, "token_urlsafe", leading_dashes)
    with app_client(max_jobs=64) as client:
        ids = []
        for _ in range(12):
            r = client.post(
                "/v1/render", files={"mesh": ("q.obj", QUAD)}, data={"params": json.dumps(RENDER)}
            )
            assert r.status_code == 202, r.text
            ids.append(r.json()["id"])
    assert draws, "the ids come from somewhere else: this test no longer bites"
    assert not [i for i in ids if i.startswith("-")]
    assert len(set(ids)) == len(ids)

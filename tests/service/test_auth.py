"""API keys in process: open mode, key files with salted hashes, malformed entries."""

from __future__ import annotations

import logging

import pytest
from svc_helpers import app_client, assert_problem

from service.config import Settings
from service.edge import auth
from service.main import create_app


def test_open_mode_says_so_at_start_up_and_in_info(caplog):
    with caplog.at_level(logging.WARNING, logger="service"), app_client() as c:
        assert c.get("/v1/info").json()["auth"] == "open"
        assert c.post("/v1/noise/points", json={"points": [[0, 0, 0]]}).status_code == 200
    assert any("open" in r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING)


def test_a_keys_file_may_hold_salted_hashes(tmp_path):
    hashed = auth.hash_key("secret-one")
    assert "secret-one" not in hashed
    path = tmp_path / "keys"
    path.write_text(f"# operators' keys\n{hashed}\n\nplain-two  # a plain key\n")
    with app_client(api_keys_file=path) as c:
        for key in ("secret-one", "plain-two"):
            r = c.get("/v1/info", headers={"authorization": f"Bearer {key}"})
            assert r.status_code == 200 and r.json()["auth"] == "keys"
        # the file's text is not a key
        assert_problem(c.get("/v1/info", headers={"authorization": f"Bearer {hashed}"}), 401)
        assert_problem(c.get("/v1/info"), 401, "authorization")


def test_same_salt_same_hash_and_every_entry_is_compared():
    salt = bytes(range(16))
    assert auth.hash_key("k", salt) == auth.hash_key("k", salt)
    assert auth.hash_key("k", salt) != auth.hash_key("k")
    entries = [auth.parse_entry(auth.hash_key("k")), auth.parse_entry("k")]
    assert auth.match(entries, "k") is entries[0]  # the first match, after all compares
    assert auth.match(entries, "K") is None and auth.match([], "k") is None


@pytest.mark.parametrize(
    "line", ["sha256$zz$00", "sha256$00$abcd", "sha256$a$b$c"], ids=["hex", "length", "parts"]
)
def test_a_malformed_hash_stops_the_start(tmp_path, line):
    path = tmp_path / "keys"
    path.write_text(line + "\n")
    with pytest.raises(ValueError, match="hashed key"):
        create_app(Settings(device="cpu", api_keys_file=path))

"""Issue 24 item 3: under Ray Serve the memory job store runs one replica or none: a
config or a build asking for more is refused with the reason, and a second replica that
starts anyway (autoscaling, `serve run` by hand) fails to start, saying why, instead of
answering 404 for the jobs of the first."""

from __future__ import annotations

import time

import pytest
import yaml

ray = pytest.importorskip("ray", reason="ray[serve] is not installed (pip install .[ray])")
pytest.importorskip("ray.serve", reason="ray[serve] is not installed")

from service import serve_app  # noqa: E402 (after the skip: it imports ray.serve)

REDIS = {"GABORTEX_JOB_STORE": "redis://127.0.0.1:6379/0"}


def config(tmp_path, deployment: dict, env: dict | None = None) -> str:
    app = {"name": "gabortex", "import_path": "service.serve_app:build"}
    app["deployments"] = [{"name": "gabortex", **deployment}]
    if env:
        app["runtime_env"] = {"env_vars": env}
    path = tmp_path / "serve.yaml"
    path.write_text(yaml.safe_dump({"applications": [app]}))
    return str(path)


def test_gabortex_serve_refuses_replicas_that_would_lose_jobs(tmp_path):
    with pytest.raises(SystemExit) as refused:
        serve_app.check_config(str(serve_app.CONFIG), {})  # max_replicas 2, memory store
    assert "up to 2 replicas" in str(refused.value) and "GABORTEX_JOB_STORE" in str(refused.value)
    fixed = config(tmp_path, {"num_replicas": 3})
    with pytest.raises(SystemExit, match="up to 3 replicas"):
        serve_app.check_config(fixed, {"GABORTEX_JOB_STORE": "memory"})
    # Redis (the shell's or the config's), or one replica: deployed
    assert serve_app.check_config(str(serve_app.CONFIG), REDIS) is None
    assert serve_app.check_config(config(tmp_path, {"num_replicas": 3}, REDIS), {}) is None
    one = config(tmp_path, {"autoscaling_config": {"min_replicas": 1, "max_replicas": 1}})
    assert serve_app.check_config(one, {}) is None


def test_build_refuses_two_memory_replicas(monkeypatch):
    monkeypatch.setenv("GABORTEX_JOB_STORE", "memory")
    with pytest.raises(ValueError, match="GABORTEX_JOB_STORE"):
        serve_app.build({"num_replicas": 2})


def test_a_second_memory_replica_fails_to_start():
    ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False)
    try:
        first = serve_app.claim_single_replica()
        with pytest.raises(RuntimeError, match="another replica is running"):
            serve_app.claim_single_replica()
        ray.kill(first)  # the first replica gone: the next one may start
        for _ in range(50):
            try:
                serve_app.claim_single_replica()
                break
            except RuntimeError:
                time.sleep(0.1)
        else:
            raise AssertionError("the name stayed taken after its replica died")
    finally:
        ray.shutdown()

"""Buffers of large raw .npy points bodies kept between requests (`BodyBuffers`): reused
by the next body of a near size, never shared by two requests at once, bounded in bytes,
and the values of a body in a reused buffer its own."""

from __future__ import annotations

import json

import numpy as np
from svc_helpers import app_client, assert_problem, from_npy, npy

from service.bodies.buffers import TAKEN, BodyBuffers
from warp_kernels import PerlinNoise

MiB = 1 << 20


def test_a_buffer_given_back_is_taken_again_by_a_body_of_a_near_size():
    pool = BodyBuffers(64 * MiB)
    first, scope = pool.take(10 * MiB, {}), {}
    assert len(first) == 10 * MiB
    pool.give_back({TAKEN: [first.base]})
    again = pool.take(9 * MiB, scope)
    assert len(again) == 9 * MiB and np.shares_memory(again, first)
    other = pool.take(9 * MiB, {})  # the kept one is held: a buffer of its own
    assert not np.shares_memory(other, again)
    pool.give_back(scope)
    big = pool.take(40 * MiB, {})  # more than twice the kept one's size: not it
    assert not np.shares_memory(big, again)
    assert pool.kept_bytes() == 16 * MiB


def test_small_bodies_and_bodies_over_the_bound_get_buffers_of_their_own():
    pool = BodyBuffers(32 * MiB)
    scope: dict = {}
    assert len(pool.take(1 * MiB, scope)) == 1 * MiB and TAKEN not in scope
    assert len(pool.take(40 * MiB, scope)) == 40 * MiB and TAKEN not in scope
    held = [pool.take(20 * MiB, s) for s in (scope, {})]
    pool.give_back(scope)
    pool.give_back({TAKEN: [held[1].base]})
    assert pool.kept_bytes() <= 32 * MiB  # the older one dropped past the bound
    assert BodyBuffers(0).take(20 * MiB, scope) is not None and TAKEN not in scope
    # a block rounded up past the bound (48 MiB for 36) would push every other one out
    assert len(BodyBuffers(40 * MiB).take(36 * MiB, scope)) == 36 * MiB and TAKEN not in scope


def post(client, arr, params):
    return client.post(
        "/v1/noise/points",
        content=npy(arr),
        params={"params": json.dumps(params)},
        headers={"content-type": "application/x-npy", "accept": "application/x-npy"},
    )


def test_a_body_in_a_kept_buffer_gives_its_own_values():
    """Two 9.6 MB bodies in turn (the second in the first one's buffer), and a refused one
    between them: each answer is the core's for its own points."""
    n = 800_000
    params = {"noise": {"type": "perlin", "frequency": 2.0}, "mode": "solid"}
    rng = np.random.default_rng(3)
    with app_client(part_points=0) as client:
        pool = client.app.state.body_buffers
        for k in range(2):
            p = rng.uniform(-5, 5, (n, 3)).astype(np.float32)
            r = post(client, p, params)
            assert r.status_code == 200, r.text
            want = PerlinNoise(frequency=2.0).evaluate(p, mode="solid", device="cpu")
            np.testing.assert_array_equal(from_npy(r.content), want)
            assert pool.kept_bytes() == 16 * MiB  # one buffer, taken and given back
            if k == 0:
                bad = p.copy()
                bad[n - 1, 2] = np.nan
                assert_problem(post(client, bad, params), 422, "points")
                assert pool.kept_bytes() == 16 * MiB

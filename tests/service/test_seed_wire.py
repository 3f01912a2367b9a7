"""Seeds over HTTP: every bit of a seed the API accepts (0 to 2^63 - 1) changes the noise
of every type, octave sums included, and a seed it would have to truncate is refused."""

from __future__ import annotations

import numpy as np
import pytest
from svc_helpers import assert_problem

BASE_SEED = 0x1234_5678_9ABC_DEF0 & (2**63 - 1)
POINTS = np.random.default_rng(8).uniform(-2.0, 2.0, (16, 3)).tolist()
NOISES = {
    "gabor": {"type": "gabor", "frequency": 2.0, "impulses": 8.0},
    "perlin": {"type": "perlin", "frequency": 2.0},
    "wavelet": {"type": "wavelet", "frequency": 2.0, "tile_size": 8},
    "gabor-octaves": {"type": "gabor", "frequency": 2.0, "impulses": 8.0, "octaves": 2},
}


def post_points(client, noise: dict, seed: int):
    r = client.post("/v1/noise/points", json={"noise": {**noise, "seed": seed}, "points": POINTS})
    return r


@pytest.mark.parametrize("kind", list(NOISES))
def test_every_accepted_seed_bit_changes_the_noise(client, kind):
    noise = NOISES[kind]
    base = np.asarray(post_points(client, noise, BASE_SEED).json()["values"])
    assert np.std(base) > 0.05
    same = []
    for bit in range(63):
        r = post_points(client, noise, BASE_SEED ^ (1 << bit))
        assert r.status_code == 200, r.text
        if np.max(np.abs(np.asarray(r.json()["values"]) - base)) < 1e-3 * np.std(base):
            same.append(bit)
    assert not same, f"these seed bits change nothing: {same}"


@pytest.mark.parametrize("seed", [-1, 2**63, 2**64, 2**64 + 5])
def test_seeds_out_of_range_are_refused(client, seed):
    assert_problem(post_points(client, NOISES["gabor"], seed), 422, "noise.seed")

"""Statistics of the unfiltered noise against the supplement's analytic values."""

import numpy as np
import pytest

from warp_kernels import GaborNoise


@pytest.mark.parametrize("mode", ["planar", "solid"])
def test_variance_matches_eqn_11(mode):
    noise = GaborNoise(frequency=4.0, bandwidth=1.0, impulses=16.0, seed=7)
    dim = 2 if mode == "planar" else 3
    rng = np.random.default_rng(11)
    # many wavelengths so that the sample variance is a good estimate
    points = rng.uniform(-40.0, 40.0, (200_000, dim))
    v = noise.evaluate(points, mode=mode, device="cpu")
    expected = noise.variance(mode, truncated=True)
    assert abs(float(v.mean())) < 0.02 * np.sqrt(expected)
    assert float(v.var()) == pytest.approx(expected, rel=0.03)

"""The GaborNoise API: determinism, periodicity, hashing and argument checking."""

import math

import numpy as np
import pytest

from warp_kernels import GaborNoise


def test_same_seed_same_values_other_seed_other_values():
    rng = np.random.default_rng(0)
    points = rng.uniform(-5, 5, (5000, 3))
    a = GaborNoise(frequency=3.0, seed=42).evaluate(points, device="cpu")
    b = GaborNoise(frequency=3.0, seed=42).evaluate(points, device="cpu")
    c = GaborNoise(frequency=3.0, seed=43).evaluate(points, device="cpu")
    assert np.array_equal(a, b)
    assert abs(np.corrcoef(a, c)[0, 1]) < 0.05


def test_cpu_chunks_match_a_single_launch():
    """The thread-pool split of a CPU launch changes nothing but the speed."""
    noise = GaborNoise(frequency=3.0, seed=1)
    rng = np.random.default_rng(1)
    points = rng.uniform(-5, 5, (50_000, 3))
    whole = noise.evaluate(points, device="cpu")
    pieces = np.concatenate(
        [noise.evaluate(points[i : i + 999], device="cpu") for i in range(0, len(points), 999)]
    )
    assert np.array_equal(whole, pieces)


@pytest.mark.parametrize("mode", ["planar", "solid"])
def test_period_gives_exact_repeats(mode):
    dim = 2 if mode == "planar" else 3
    period = np.array([2.0, 3.0, 1.5])[:dim]
    noise = GaborNoise(frequency=4.0, seed=3, period=period)
    rng = np.random.default_rng(2)
    points = rng.uniform(0, 2, (4000, dim))
    base = noise.evaluate(points, mode=mode, device="cpu")
    for shift in [1, -2, 7]:
        for axis in range(dim):
            moved = points.copy()
            moved[:, axis] += shift * period[axis]
            err = np.abs(noise.evaluate(moved, mode=mode, device="cpu") - base)
            # equal up to float rounding; a kernel whose edge (envelope = t) passes within
            # rounding of a point may flip in or out, a jump of at most t
            assert np.mean(err < 2e-4) > 0.995 and err.max() <= noise.truncation, (shift, axis)
    # and it is still noise, with its full variance
    assert base.var() > 0.7 * noise.variance(mode)


def test_period_smaller_than_the_kernel_radius_still_repeats():
    noise = GaborNoise(frequency=2.0, bandwidth=0.5, seed=3, period=0.25)
    assert noise.radius > 0.25
    rng = np.random.default_rng(3)
    points = rng.uniform(0, 1, (2000, 2))
    a = noise.evaluate(points, mode="planar", device="cpu")
    err = np.abs(noise.evaluate(points + [0.25, -0.5], mode="planar", device="cpu") - a)
    assert np.mean(err < 2e-4) > 0.995 and err.max() <= noise.truncation


def test_cell_hash_has_no_short_period():
    """The 2011 example shader repeats every 256 cells; this hash must not."""
    noise = GaborNoise(frequency=4.0, seed=0)
    rng = np.random.default_rng(4)
    points = rng.uniform(-20, 20, (20_000, 3))  # spread out: nearly independent samples
    base = noise.evaluate(points, device="cpu")
    for cells in [64, 128, 256, 512, 4096]:
        shifted = noise.evaluate(points + [cells * noise.radius, 0.0, 0.0], device="cpu")
        assert abs(np.corrcoef(base, shifted)[0, 1]) < 0.05, cells


def test_far_from_the_origin_the_noise_keeps_its_statistics():
    noise = GaborNoise(frequency=4.0, seed=5)
    rng = np.random.default_rng(5)
    points = rng.uniform(-20, 20, (50_000, 3)) + 5.0e3
    v = noise.evaluate(points, device="cpu")
    assert v.var() == pytest.approx(noise.variance("solid", truncated=True), rel=0.05)


def test_empty_input_gives_empty_output():
    v = GaborNoise().evaluate(np.zeros((0, 3)), device="cpu")
    assert v.shape == (0,) and v.dtype == np.float32


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"frequency": 0.0}, "frequency"),
        ({"frequency": -1.0}, "frequency"),
        ({"frequency": math.nan}, "frequency"),
        ({"bandwidth": 0.0}, "bandwidth"),
        ({"impulses": -3.0}, "impulses"),
        ({"spectrum": "pink"}, "spectrum"),
        ({"direction": (0.0, 0.0, 0.0)}, "direction"),
        ({"direction": (1.0, 0.0)}, "direction"),
        ({"truncation": 0.0}, "truncation"),
        ({"truncation": 1.5}, "truncation"),
        ({"seed": 1.5}, "seed"),
        ({"period": -1.0}, "period"),
        ({"period": [1.0, math.inf]}, "period"),
        ({"spectrum": "spread", "angle": 0.0}, "angle"),
    ],
)
def test_bad_parameters_raise_naming_the_argument(kwargs, field):
    with pytest.raises(ValueError, match=f"^{field}:"):
        GaborNoise(**kwargs)


@pytest.mark.parametrize(
    "call, field",
    [
        (dict(points=np.zeros((4, 2))), "points"),
        (dict(points=np.zeros(3)), "points"),
        (dict(points=np.array([[0.0, math.nan, 0.0]])), "points"),
        (dict(points=[["a", "b", "c"]]), "points"),
        (dict(points=np.zeros((4, 3)), mode="cubist"), "mode"),
        (dict(points=np.zeros((4, 3)), mode="surface"), "normals"),
        (dict(points=np.zeros((4, 3)), normals=np.zeros((4, 3)), mode="surface"), "normals"),
        (dict(points=np.zeros((4, 3)), normals=np.ones((3, 3)), mode="surface"), "normals"),
        (dict(points=np.zeros((4, 3)), footprint=np.zeros((4, 2, 2))), "footprint"),
        (dict(points=np.zeros((4, 3)), footprint=np.full((4, 3, 2), math.inf)), "footprint"),
        (dict(points=np.zeros((4, 2)), mode="planar", footprint=np.zeros((4, 3, 2))), "footprint"),
        (dict(points=np.zeros((4, 3)), device="tpu:7"), "device"),
    ],
)
def test_bad_evaluate_arguments_raise_naming_the_argument(call, field):
    with pytest.raises(ValueError, match=f"^{field}:"):
        GaborNoise().evaluate(**call)

"""GaborNoise.evaluate's host paths: float32 input taken as it is, the chunked two-lane path
(what CUDA runs, here on the CPU) equal to one resident launch, and float32's range."""

import numpy as np
import pytest

from warp_kernels import GaborNoise
from warp_kernels.args import check_inputs


def inputs(mode, n, seed=0):
    rng = np.random.default_rng(seed)
    dim = 2 if mode == "planar" else 3
    points = rng.uniform(-8.0, 8.0, (n, dim))
    normals = rng.normal(size=(n, 3))
    footprint = rng.normal(size=(n, dim, 2)) * 0.05
    return points, normals, footprint


@pytest.mark.parametrize("mode", ["planar", "solid", "surface"])
def test_float32_input_and_chunked_lanes_give_the_same_values(mode):
    noise = GaborNoise(frequency=3.0, seed=11)
    points, normals, footprint = inputs(mode, 5003)
    for fp in (None, footprint):
        want = noise.evaluate(points, normals=normals, footprint=fp, mode=mode, device="cpu")
        assert want.dtype == np.float32 and np.abs(want).max() > 0.5
        f32 = None if fp is None else fp.astype(np.float32)
        got = noise.evaluate(
            points.astype(np.float32), normals.astype(np.float32), f32, mode=mode, device="cpu"
        )
        np.testing.assert_array_equal(got, want)
        pts, nrm, _, fp32 = check_inputs(points, normals, fp, mode, np.float32)
        host = [
            pts,
            nrm if mode == "surface" else None,
            None if fp32 is None else np.ascontiguousarray(np.swapaxes(fp32, 1, 2)),
        ]
        for chunk in (701, 5003, 1 << 20):  # many chunks in two lanes, one, one partial
            got = noise._evaluate_streamed(host, mode, "cpu", chunk=chunk)
            np.testing.assert_array_equal(got, want)


def test_points_past_float32_range_are_rejected():
    with pytest.raises(ValueError, match="^points: contains NaN or infinite values"):
        GaborNoise().evaluate(np.array([[1.0e39, 0.0, 0.0]]), device="cpu")


def test_input_arrays_are_not_modified():
    noise = GaborNoise(period=2.0)
    points, normals, footprint = inputs("surface", 100)
    before = [a.copy() for a in (points, normals, footprint)]
    noise.evaluate(points, normals, footprint, mode="surface", device="cpu")
    for a, b in zip((points, normals, footprint), before, strict=True):
        np.testing.assert_array_equal(a, b)

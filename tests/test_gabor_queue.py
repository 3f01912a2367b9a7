"""The queued kernels (what CUDA runs where gabor.QUEUED_ON_CUDA is set: accepted impulses
queued, their terms summed after the point's last cell) sum the very terms of the direct
kernels (what the CPU runs). The 2-slot test kernels drain after each x layer of cells,
the other drain `gabor_kernel` offers.

Both tables are launched here on the CPU, where a thread is one lane: the queue changes
when a term is computed, not which terms are summed, so every output agrees up to the
rounding of a sum taken in another order (where the queue was full). Both queues overflow
here (a kernel's support holds 16 impulses on average unfiltered, over three x layers of
cells, and these footprints up to two wavelengths wide accept many more), so the path
that sums a term at once when the queue is full is taken too. A term dropped, summed
twice or read from the wrong slot moves a value by a whole kernel's amplitude."""

import functools
import math

import numpy as np
import pytest
import warp as wp

from warp_kernels import GaborNoise, _runtime, gabor

_runtime.init()

N = 4000


@functools.cache
def small_queue_table(queue_len: int) -> tuple:
    """Every variant with a `queue_len`-slot queue drained after each x layer, built once."""
    return gabor.kernel_variants(defer=queue_len, drain="layer", module="unique")


def inputs(mode: str, wavelengths: float, frequency: float):
    rng = np.random.default_rng(5)
    dim = 2 if mode == "planar" else 3
    points = rng.uniform(-20, 20, (N, dim))
    normals = rng.normal(size=(N, 3))
    width = wavelengths / frequency
    footprint = rng.normal(size=(N, dim, 2)) * width * rng.uniform(0.2, 1.0, (N, 1, 1))
    return points, (normals if mode == "surface" else None), footprint


def evaluate_with(monkeypatch, table, noise, points, **kw):
    for module in {k.module for by_mode in table for pair in by_mode for k in pair}:
        wp.load_module(module, device="cpu")  # before the pool's threads launch
    with monkeypatch.context() as m:
        m.setattr(gabor, "kernel_table", lambda device: table)
        return noise.evaluate(points, device="cpu", **kw)


@pytest.mark.parametrize("mode", ["planar", "solid", "surface"])
@pytest.mark.parametrize("output", ["value", "phase", "gradient"])
@pytest.mark.parametrize("queue", ["production", "small"])
@pytest.mark.parametrize("filtered", [True, False])
def test_queued_kernels_sum_the_same_terms(monkeypatch, mode, output, queue, filtered):
    noise = GaborNoise(frequency=3.0, spectrum="isotropic", seed=11)
    # footprints up to two wavelengths: wide supports, many accepted impulses a layer
    points, normals, footprint = inputs(mode, 2.0, noise.frequency)
    if not filtered:
        footprint = None  # the unfiltered variants, what a launch without footprints runs
    kw = dict(mode=mode, normals=normals, footprint=footprint, output=output)
    direct = noise.evaluate(points, device="cpu", **kw)
    table = gabor.GABOR_QUEUED_KERNELS if queue == "production" else small_queue_table(2)
    queued = evaluate_with(monkeypatch, table, noise, points, **kw)
    assert queued.shape == direct.shape
    sigma = math.sqrt(noise.variance(mode))
    if output == "phase":
        # an angle: compare the unit phasors (|F z| near 0 makes the angle ill-conditioned)
        z = np.exp(1j * direct), np.exp(1j * queued)
        assert np.mean(np.abs(z[0] - z[1]) < 1e-3) > 0.999
    elif output == "gradient":
        scale = sigma * 2 * math.pi * noise.frequency
        np.testing.assert_allclose(queued, direct, rtol=0, atol=2e-5 * scale)
    else:
        np.testing.assert_allclose(queued, direct, rtol=0, atol=2e-6 * sigma)
    # not trivially equal: the footprints leave most of the noise standing
    assert np.std(direct) > 0.05 * (sigma if output == "value" else 1.0)


@pytest.mark.skipif(not wp.is_cuda_available(), reason="no CUDA device")
@pytest.mark.parametrize("mode", ["planar", "solid", "surface"])
@pytest.mark.parametrize("output", ["value", "quadrature", "gradient"])
def test_queued_kernels_on_cuda_match_the_cpu(monkeypatch, mode, output):
    """With QUEUED_ON_CUDA set, CUDA runs the queued kernels: the same function as the
    CPU's direct kernels, up to float rounding (fast math on CUDA, the sum's order)."""
    noise = GaborNoise(frequency=3.0, spectrum="isotropic", seed=11)
    points, normals, footprint = inputs(mode, 1.0, noise.frequency)
    kw = dict(mode=mode, normals=normals, footprint=footprint, output=output)
    cpu = noise.evaluate(points, device="cpu", **kw)
    monkeypatch.setattr(gabor, "QUEUED_ON_CUDA", True)
    assert gabor.kernel_table("cuda:0") is gabor.GABOR_QUEUED_KERNELS
    gpu = noise.evaluate(points, device="cuda:0", **kw)
    scale = math.sqrt(noise.variance(mode))
    if output == "gradient":
        scale *= 2 * math.pi * noise.frequency
    err = np.abs(gpu - cpu).reshape(len(points), -1).max(axis=1)
    assert np.mean(err < 1e-3 * scale) > 0.999
    assert np.all(np.isfinite(gpu))

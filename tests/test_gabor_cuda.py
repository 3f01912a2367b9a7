"""CUDA evaluates the same function as the CPU (skipped where no GPU is present)."""

import math

import numpy as np
import pytest
import warp as wp

from warp_kernels import GaborNoise, _runtime

_runtime.init()
pytestmark = pytest.mark.skipif(not wp.is_cuda_available(), reason="no CUDA device")


@pytest.mark.parametrize("spectrum", ["isotropic", "anisotropic", "band"])
@pytest.mark.parametrize("mode", ["planar", "solid", "surface"])
@pytest.mark.parametrize("filtered", [False, True])
def test_cuda_matches_cpu(spectrum, mode, filtered):
    noise = GaborNoise(frequency=3.0, spectrum=spectrum, direction=(0.2, 0.5, 0.84), seed=17)
    rng = np.random.default_rng(0)
    n = 20_000
    dim = 2 if mode == "planar" else 3
    points = rng.uniform(-50, 50, (n, dim))
    normals = rng.normal(size=(n, 3))
    footprint = None
    if filtered:
        footprint = rng.normal(size=(n, dim, 2)) * np.exp(rng.uniform(-6, 0, (n, 1, 1)))
    kw = dict(normals=normals if mode == "surface" else None, footprint=footprint, mode=mode)
    cpu = noise.evaluate(points, device="cpu", **kw)
    gpu = noise.evaluate(points, device="cuda:0", **kw)
    sigma = math.sqrt(noise.variance(mode))
    err = np.abs(cpu - gpu)
    # equal up to float rounding (kernels on the support's edge may flip: at most t)
    assert np.mean(err < 1e-3 * sigma) > 0.999
    assert err.max() <= noise.truncation + 1e-3
    assert np.all(np.isfinite(gpu))


@pytest.mark.parametrize("mode", ["surface", "solid"])
def test_cuda_render_matches_cpu(mode):
    """The device-side hit compaction feeds the noise the same points as the CPU path."""
    trimesh = pytest.importorskip("trimesh")
    from warp_kernels import raycast

    mesh = trimesh.creation.icosphere(subdivisions=3)
    noise = GaborNoise(frequency=6.0, seed=3)
    kw = dict(mode=mode, vertex_normals=mesh.vertex_normals)
    cam = None
    results = [
        raycast.render(mesh.vertices, mesh.faces, noise, cam, device=d, **kw)
        for d in ("cpu", "cuda:0")
    ]
    cpu, gpu = results
    hit = (cpu.mask > 0) & (gpu.mask > 0)
    assert np.mean(cpu.mask == gpu.mask) > 0.999 and hit.sum() > 1000
    err = np.abs(cpu.value[hit] - gpu.value[hit])
    sigma = math.sqrt(noise.variance(mode))
    # the same hits up to float rounding, so the same values up to rounding, except where a
    # kernel on its support's edge is kept on one device and cut on the other: each such
    # kernel is worth at most t (a filtered kernel's amplitude is at most 1), and a pixel
    # meets at most a couple of them
    assert np.mean(err < 1e-3 * sigma) > 0.99
    assert err.max() <= 2.0 * noise.truncation + 1e-3
    assert np.all(np.isfinite(gpu.value))


@pytest.mark.parametrize(
    "field, row, bad",
    [("points", 3, np.nan), ("normals", 1_500_000, 0.0), ("footprint", 2_000_001, np.inf)],
)
def test_cuda_value_tests_say_what_the_cpu_says(field, row, bad):
    """The staging kernel tests the values on the device, in chunks and lanes; the error is
    the CPU's, word for word, and a later good call on the same lanes is unaffected."""
    noise = GaborNoise(frequency=3.0, impulses=1.0)
    rng = np.random.default_rng(1)
    n = 2_500_000  # three chunks over two lanes
    arrays = {
        "points": rng.uniform(-5, 5, (n, 3)).astype(np.float32),
        "normals": rng.normal(size=(n, 3)).astype(np.float32),
        "footprint": (rng.normal(size=(n, 3, 2)) * 0.01).astype(np.float32),
    }
    good = [a.copy() for a in arrays.values()]
    arrays[field][row] = bad
    kw = dict(mode="surface")
    with pytest.raises(ValueError) as cpu_error:
        noise.evaluate(*arrays.values(), device="cpu", **kw)
    with pytest.raises(ValueError) as gpu_error:
        noise.evaluate(*arrays.values(), device="cuda:0", **kw)
    assert str(gpu_error.value) == str(cpu_error.value)
    gpu = noise.evaluate(*good, device="cuda:0", **kw)[:1000]
    err = np.abs(gpu - noise.evaluate(*(a[:1000] for a in good), device="cpu", **kw))
    assert np.mean(err < 1e-3) > 0.99 and err.max() <= noise.truncation + 1e-3


@pytest.mark.parametrize("output", ["quadrature", "phase", "intensity", "sine", "gradient"])
@pytest.mark.parametrize("mode", ["planar", "solid", "surface"])
@pytest.mark.parametrize("filtered", [False, True])
def test_cuda_outputs_match_cpu(output, mode, filtered):
    """The complex and gradient variants agree across devices as the value does."""
    noise = GaborNoise(frequency=3.0, spectrum="band", direction=(0.2, 0.5, 0.84), seed=17)
    rng = np.random.default_rng(1)
    n = 20_000
    dim = 2 if mode == "planar" else 3
    points = rng.uniform(-50, 50, (n, dim))
    normals = rng.normal(size=(n, 3))
    footprint = None
    if filtered:
        footprint = rng.normal(size=(n, dim, 2)) * np.exp(rng.uniform(-6, -1, (n, 1, 1)))
    kw = dict(normals=normals if mode == "surface" else None, footprint=footprint, mode=mode)
    cpu = noise.evaluate(points, device="cpu", output=output, **kw).astype(np.float64)
    gpu = noise.evaluate(points, device="cuda:0", output=output, **kw).astype(np.float64)
    assert cpu.shape == gpu.shape and np.all(np.isfinite(gpu))
    if output == "gradient":
        scale = math.sqrt(noise.gradient_variance(mode))
        err = np.max(np.abs(cpu - gpu), axis=1)
        # a cut kernel's gradient: t (|C^-1 d| + 2 pi |omega|), |C^-1 d| <= sqrt(q_max / p)
        p = 1.0 / (2 * math.pi * noise.a**2)
        reach = math.sqrt(-2 * math.log(noise.truncation) / p)
        edge = noise.truncation * (2 * math.pi * noise.frequency * 2 + reach)
    elif output in ("phase", "sine"):
        # ill-conditioned where |z| is small: compare where |z| > 0.1 sigma, where a kernel
        # of amplitude <= t flipped at its support's edge moves them by at most t / |z|
        sigma = math.sqrt(noise.variance(mode))
        r = noise.evaluate(points, device="cpu", output="intensity", **kw)
        big = r > 0.1 * sigma
        diff = np.angle(np.exp(1j * (cpu - gpu))) if output == "phase" else cpu - gpu
        err = np.abs(diff)[big]
        scale, edge = 1.0, noise.truncation / (0.1 * sigma)
    else:
        scale = math.sqrt(noise.variance(mode))
        err = np.abs(cpu - gpu)
        edge = noise.truncation
    # equal up to float rounding, except kernels on their support's edge (one kernel each)
    assert np.mean(err < 1e-3 * scale) > 0.999
    assert err.max() <= 2 * edge + 1e-3 * scale

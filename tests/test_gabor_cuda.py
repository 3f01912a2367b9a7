"""CUDA evaluates the same function as the CPU (skipped where no GPU is present)."""

import math

import numpy as np
import pytest
import warp as wp

from warp_kernels import Fractal, GaborNoise, MappedNoise, _runtime
from warp_kernels.noise import OUTPUTS, EvalContext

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
    from warp_kernels import render

    mesh = trimesh.creation.icosphere(subdivisions=3)
    noise = GaborNoise(frequency=6.0, seed=3)
    kw = dict(mode=mode, vertex_normals=mesh.vertex_normals)
    cam = None
    results = [
        render.render(mesh.vertices, mesh.faces, noise, cam, device=d, **kw)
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


def assert_outputs_agree(output, cpu, gpu, sigma, grad_scale, edge, grad_edge, r, q):
    """CPU and CUDA values of one output agree up to float rounding (1e-3 of the output's
    scale on all but 0.1 % of the points), except kernels on their support's edge kept on
    one device and cut on the other: at most `edge` of value and `grad_edge` of gradient
    each, two of them at a point. The phase and its profiles are compared where they are
    well conditioned: the phase, sine and sawtooth where |z| = r > 0.1 sigma (a change dz
    moves the phase by at most |dz| / r), the square where |Im z| = |q| exceeds what the
    devices may differ by (2 edge + 1e-3 sigma), where the sign must be the same."""
    assert cpu.shape == gpu.shape and np.all(np.isfinite(gpu))
    if output == "gradient":
        err = np.max(np.abs(cpu - gpu), axis=1)
        scale, limit = grad_scale, grad_edge
    elif output in ("phase", "sine", "sawtooth"):
        big = r > 0.1 * sigma
        diff = cpu - gpu
        unit = 1.0 / math.pi if output == "sawtooth" else 1.0
        if output == "phase":
            diff = np.angle(np.exp(1j * diff))  # the same angle on either side of the cut
        elif output == "sawtooth":
            diff = diff - 2.0 * np.round(diff / 2.0)  # phase / pi: the cut is a jump of 2
        err = np.abs(diff)[big]
        scale, limit = unit, unit * edge / (0.1 * sigma)
    elif output == "square":
        big = np.abs(q) > 2 * edge + 1e-3 * sigma
        assert np.mean(big) > 0.5  # t = 0.05: most points, not all
        err = np.abs(cpu - gpu)[big]
        scale, limit = 1.0, 0.0
    else:
        err = np.abs(cpu - gpu)
        scale, limit = sigma, edge
    assert np.mean(err < 1e-3 * scale) > 0.999, output
    assert err.max() <= 2 * limit + 1e-3 * scale, (output, err.max())


def gradient_edge(noise):
    """A cut kernel's gradient: t (|C^-1 d| + 2 pi |omega|), |C^-1 d| <= sqrt(q_max / p),
    |omega| below twice the frequency for the spectra used here."""
    p = 1.0 / (2 * math.pi * noise.a**2)
    reach = math.sqrt(-2 * math.log(noise.truncation) / p)
    return noise.truncation * (2 * math.pi * noise.frequency * 2 + reach)


def device_inputs(n, mode, filtered, rng, spread=50.0):
    """Points, normals (surface mode, else None) and footprints of sizes exp(-6) to
    exp(-1) (or None), drawn from `rng` in that order."""
    dim = 2 if mode == "planar" else 3
    points = rng.uniform(-spread, spread, (n, dim))
    normals = rng.normal(size=(n, 3))
    normals = normals if mode == "surface" else None
    footprint = None
    if filtered:
        footprint = rng.normal(size=(n, dim, 2)) * np.exp(rng.uniform(-6, -1, (n, 1, 1)))
    return points, normals, footprint


@pytest.mark.parametrize(
    "output", ["quadrature", "phase", "intensity", "sine", "square", "sawtooth", "gradient"]
)
@pytest.mark.parametrize("mode", ["planar", "solid", "surface"])
@pytest.mark.parametrize("filtered", [False, True])
def test_cuda_outputs_match_cpu(output, mode, filtered):
    """The complex and gradient variants agree across devices as the value does."""
    noise = GaborNoise(frequency=3.0, spectrum="band", direction=(0.2, 0.5, 0.84), seed=17)
    rng = np.random.default_rng(1)
    points, normals, footprint = device_inputs(20_000, mode, filtered, rng)
    kw = dict(normals=normals, footprint=footprint, mode=mode)
    cpu = noise.evaluate(points, device="cpu", output=output, **kw).astype(np.float64)
    gpu = noise.evaluate(points, device="cuda:0", output=output, **kw).astype(np.float64)
    r = noise.evaluate(points, device="cpu", output="intensity", **kw)
    q = noise.evaluate(points, device="cpu", output="quadrature", **kw)
    sigma = math.sqrt(noise.variance(mode))
    grad_scale = math.sqrt(noise.gradient_variance(mode))
    edge = noise.truncation
    assert_outputs_agree(output, cpu, gpu, sigma, grad_scale, edge, gradient_edge(noise), r, q)


def launch_on(noise, points, normals, footprint, mode, output, device):
    """`noise.launch` on Warp arrays made on `device`, its result as numpy float64."""
    vec = wp.vec2 if mode == "planar" else wp.vec3

    def put(a, dtype):
        return (
            None
            if a is None
            else wp.array(np.ascontiguousarray(a, np.float32), dtype, device=device)
        )

    ju = None if footprint is None else footprint[:, :, 0]
    jv = None if footprint is None else footprint[:, :, 1]
    ctx = EvalContext(
        put(points, vec),
        put(normals, wp.vec3),
        put(ju, vec),
        put(jv, vec),
        mode,
        device=device,
        output=output,
    )
    out = noise.launch(ctx)
    return out.numpy().astype(np.float64)


A3 = np.array([[1.1, 0.2, 0.0], [0.0, 0.9, 0.1], [0.1, 0.0, 1.3]])
A2 = np.array([[1.2, 0.3], [-0.2, 0.8]])


@pytest.mark.parametrize("kind", ["fractal", "mapped"])
@pytest.mark.parametrize("mode", ["planar", "solid", "surface"])
@pytest.mark.parametrize("filtered", [False, True])
def test_cuda_fractal_and_mapped_outputs_match_cpu(kind, mode, filtered):
    """Octave sums and mapped noise, every output, through `evaluate` on CUDA and through
    `launch` on CUDA arrays (octaves summed, points mapped and gradients mapped back on
    the device), against `evaluate` on the CPU. An octave sum may flip a kernel in every
    octave (gain^k of an octave's edge each); a mapping scales gradients by up to |A|."""
    base = GaborNoise(frequency=2.0, spectrum="band", direction=(0.2, 0.5, 0.84), seed=23)
    if kind == "fractal":
        noise = Fractal(base, octaves=3, lacunarity=2.0, gain=0.5)
        edge = sum(noise.gain**k * o.truncation for k, o in enumerate(noise.layers))
        grad_edge = sum(noise.gain**k * gradient_edge(o) for k, o in enumerate(noise.layers))
    else:
        a = A2 if mode == "planar" else A3
        noise = MappedNoise(base, a, np.full(len(a), 0.3))
        edge, grad_edge = base.truncation, gradient_edge(base) * np.linalg.norm(a, 2)
    rng = np.random.default_rng(2)
    points, normals, footprint = device_inputs(5000, mode, filtered, rng, spread=20.0)
    kw = dict(normals=normals, footprint=footprint, mode=mode)
    r = noise.evaluate(points, device="cpu", output="intensity", **kw)
    q = noise.evaluate(points, device="cpu", output="quadrature", **kw)
    sigma = math.sqrt(noise.variance(mode))
    grad_scale = math.sqrt(noise.gradient_variance(mode))
    assert noise.outputs(mode) == OUTPUTS
    for output in OUTPUTS:
        cpu = noise.evaluate(points, device="cpu", output=output, **kw).astype(np.float64)
        gpu = noise.evaluate(points, device="cuda:0", output=output, **kw).astype(np.float64)
        assert_outputs_agree(output, cpu, gpu, sigma, grad_scale, edge, grad_edge, r, q)
        gpu = launch_on(noise, points, normals, footprint, mode, output, "cuda:0")
        assert_outputs_agree(output, cpu, gpu, sigma, grad_scale, edge, grad_edge, r, q)

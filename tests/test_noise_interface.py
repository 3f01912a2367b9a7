"""The noise interface (`warp_kernels.noise.Noise`): every noise of the core implements it,
`launch` on device arrays equals `evaluate` on the same float32 inputs, the object-to-noise
mapping (`MappedNoise`) against its numpy twin and the change-of-variables laws, and renders
that hand any noise to the same device path."""

import numpy as np
import pytest
import trimesh
import warp as wp

from warp_kernels import (
    Fractal,
    GaborNoise,
    MappedNoise,
    Noise,
    PerlinNoise,
    WaveletNoise,
    interaction,
    mapping,
    mesh,
    raycast,
    render,
)
from warp_kernels.camera import frame_mesh
from warp_kernels.noise import OUTPUTS, EvalContext, check_noise

DEV = "cpu"
A3 = np.array([[1.1, 0.2, 0.0], [0.0, 0.9, 0.1], [0.1, 0.0, 1.3]])
T3 = np.array([0.3, -1.0, 2.0])


def noises():
    g = GaborNoise(frequency=3.0, impulses=8.0, seed=5)
    return {
        "gabor": g,
        "perlin": PerlinNoise(frequency=3.0, octaves=2),
        "wavelet": WaveletNoise(frequency=3.0, tile_size=16, octaves=2),
        "fractal": Fractal(g, octaves=3, gain=0.6),
        "fractal_wavelet": Fractal(WaveletNoise(frequency=2.0, tile_size=16), octaves=2),
    }


def inputs(mode, n=600, seed=0):
    rng = np.random.default_rng(seed)
    dim = 2 if mode == "planar" else 3
    p = rng.uniform(-2, 2, (n, dim)).astype(np.float32)
    nrm = rng.standard_normal((n, 3)).astype(np.float32) if mode == "surface" else None
    fp = rng.normal(0, 0.08, (n, dim, 2)).astype(np.float32)
    return p, nrm, fp


def put(a):
    if a is None:
        return None
    vec = wp.vec2 if a.shape[-1] == 2 else wp.vec3
    return wp.array(np.ascontiguousarray(a), dtype=vec, device=DEV)


def launch(noise, mode, p, nrm, fp):
    fu, fv = (None, None) if fp is None else (put(fp[:, :, 0]), put(fp[:, :, 1]))
    return noise.launch(EvalContext(put(p), put(nrm), fu, fv, mode=mode, device=DEV)).numpy()


def test_every_core_noise_implements_the_interface():
    for noise in [*noises().values(), MappedNoise(GaborNoise(), A3, T3)]:
        assert isinstance(noise, Noise)
        check_noise(noise)
    for bad in (object(), np.zeros(3), lambda p: p):
        assert not isinstance(bad, Noise)
        with pytest.raises(ValueError, match="^noise:"):
            check_noise(bad)
    with pytest.raises(ValueError, match="^noise:"):
        render.render(np.eye(3), [[0, 1, 2]], object(), device=DEV)


@pytest.mark.parametrize("name", list(noises()))
@pytest.mark.parametrize("mode", ["planar", "solid", "surface"])
def test_launch_on_device_arrays_equals_evaluate(name, mode):
    noise = noises()[name]
    p, nrm, fp = inputs(mode)
    for footprint in (None, fp):
        want = noise.evaluate(p, nrm, footprint, mode=mode, device=DEV)
        got = launch(noise, mode, p, nrm, footprint)
        assert got.dtype == np.float32 and got.shape == (len(p),)
        np.testing.assert_array_equal(got, want)
        assert want.std() > 0.05
    empty_nrm = put(None if nrm is None else nrm[:0])
    empty = noise.launch(EvalContext(put(p[:0]), empty_nrm, mode=mode, device=DEV))
    assert empty.shape == (0,)


@pytest.mark.parametrize("name", [*noises(), "mapped"])
@pytest.mark.parametrize("mode", ["planar", "solid", "surface"])
def test_every_output_launches_as_it_evaluates(name, mode):
    """Every output a noise defines, on device arrays and from host arrays: the same
    numbers (an octave sum's phase is numpy's atan2 on the host, Warp's on the device:
    within two ulps of pi; a mapped noise's inputs round once more on the device)."""
    if name == "mapped":
        a, t = (A3[:2, :2], T3[:2]) if mode == "planar" else (A3, T3)
        noise = MappedNoise(GaborNoise(frequency=3.0, impulses=8.0, seed=5), a, t)
    else:
        noise = noises()[name]
    p, nrm, fp = inputs(mode)
    outputs = noise.outputs(mode)
    assert outputs[0] == "value" and set(outputs) <= set(OUTPUTS)
    width = 3 if mode == "solid" else 2
    for output in outputs:
        for footprint in (None, fp):
            want = noise.evaluate(p, nrm, footprint, mode=mode, device=DEV, output=output)
            fu, fv = (None, None) if footprint is None else (put(fp[:, :, 0]), put(fp[:, :, 1]))
            at = EvalContext(put(p), put(nrm), fu, fv, mode=mode, device=DEV, output=output)
            got = noise.launch(at)
            got = got.numpy()
            shape = (len(p), width) if output == "gradient" else (len(p),)
            assert got.dtype == np.float32 and got.shape == shape == want.shape, output
            if name == "mapped":
                scale = np.abs(want).max()
                np.testing.assert_allclose(got, want, atol=2e-5 * scale, err_msg=output)
            elif name == "fractal" and output in ("phase", "sawtooth"):
                np.testing.assert_allclose(got, want, atol=5e-7, err_msg=output)
            else:
                np.testing.assert_array_equal(got, want, err_msg=output)


def test_variance_truncation_and_spectrum_capability():
    ns = noises()
    g = ns["gabor"]
    assert g.variance("solid", truncated=True) < g.variance("solid")
    for name in ("perlin", "wavelet"):
        assert ns[name].variance("solid", truncated=True) == ns[name].variance("solid")
        assert not ns[name].has_spectrum()
        with pytest.raises(NotImplementedError):
            ns[name].power_spectrum(np.zeros((1, 3)))
    f = ns["fractal"]
    want = sum(0.6 ** (2 * k) * layer.variance("solid", True) for k, layer in enumerate(f.layers))
    assert f.variance("solid", truncated=True) == pytest.approx(want, rel=1e-12)
    assert f.has_spectrum() and not ns["fractal_wavelet"].has_spectrum()
    xi = np.random.default_rng(1).normal(0, 4, (50, 3))
    want = sum(0.6 ** (2 * k) * layer.power_spectrum(xi) for k, layer in enumerate(f.layers))
    np.testing.assert_allclose(f.power_spectrum(xi), want, rtol=1e-12)


def test_mapping_kernels_match_their_numpy_twin():
    p, nrm, fp = inputs("surface", 5000, seed=3)
    for a, t in ((A3, T3), (A3[:2, :2], T3[:2])):
        x = p[:, : len(a)]
        kernel = mapping.mapping_affine3_kernel if len(a) == 3 else mapping.mapping_affine2_kernel
        mat, vec = (wp.mat33d, wp.vec3d) if len(a) == 3 else (wp.mat22d, wp.vec2d)
        got = mapping._run(kernel, put(x), [mat(a), vec(*t)], put(x).dtype, DEV).numpy()
        np.testing.assert_array_equal(got, mapping.reference_map(a, t, x))
        # within one float32 rounding of numpy's matmul (which may add in another order)
        np.testing.assert_allclose(got, x @ a.T + t, rtol=2e-7, atol=1e-7)
    unit = mapping.unit_normals(put(nrm), DEV).numpy()
    nd = nrm.astype(np.float64)
    np.testing.assert_array_equal(unit, (nd / np.linalg.norm(nd, axis=1)[:, None]).astype("f4"))
    lifted = mapping.lift3(put(p[:, :2]), DEV).numpy()
    np.testing.assert_array_equal(lifted, np.column_stack([p[:, :2], np.zeros(len(p))]))


def test_mapped_noise_is_the_noise_at_a_p_plus_t():
    g = GaborNoise(frequency=2.0, seed=4)
    mapped = MappedNoise(g, A3, T3)
    p, nrm, fp = inputs("surface", 800, seed=5)
    pd = p.astype(np.float64)
    m = nrm @ np.linalg.inv(A3)
    m /= np.linalg.norm(m, axis=1, keepdims=True)
    fp_mapped = np.einsum("ij,njk->nik", A3, fp)
    want = g.evaluate(pd @ A3.T + T3, m, fp_mapped, mode="surface", device=DEV)
    got = mapped.evaluate(p, nrm, fp, mode="surface", device=DEV)
    np.testing.assert_array_equal(got, want)
    # on the device: the same up to one float32 rounding of the mapped inputs
    np.testing.assert_allclose(launch(mapped, "surface", p, nrm, fp), want, atol=2e-5)
    assert want.std() > 0.1


def test_mapped_normals_stay_normal_to_mapped_footprints():
    # tangents v (n . v = 0) map with A, normals with A^-T: (A^-T n) . (A v) = n . v = 0
    rng = np.random.default_rng(6)
    n = rng.standard_normal((300, 3))
    t1 = np.cross(n, rng.standard_normal((300, 3)))
    t2 = np.cross(n, t1)
    fp = np.stack([t1, t2], axis=-1)
    pts, m, j = MappedNoise(GaborNoise(), A3, T3).to_noise_space(rng.normal(size=(300, 3)), n, fp)
    np.testing.assert_allclose(np.linalg.norm(m, axis=1), 1.0, rtol=1e-12)
    np.testing.assert_allclose(np.einsum("ni,nik->nk", m, j), 0.0, atol=1e-12)
    assert np.abs(np.einsum("ni,nik->nk", n / np.linalg.norm(n, axis=1)[:, None], j)).max() > 0.1


def test_mapped_spectrum_integrates_to_the_same_variance():
    # S(A^-T xi) / |det A| is S after the change of variables xi = A^T u: same integral
    g = GaborNoise(frequency=2.0, spectrum="anisotropic", direction=(1.0, 0.5, 0.0))
    a = np.array([[1.4, 0.3], [-0.2, 0.8]])
    mapped = MappedNoise(g, a, [0.5, 0.25])
    axis = np.linspace(-8, 8, 321)
    xx, yy = np.meshgrid(axis, axis)
    xi = np.column_stack([xx.ravel(), yy.ravel()])
    cell = (axis[1] - axis[0]) ** 2
    plain = g.power_spectrum(xi).sum() * cell
    moved = mapped.power_spectrum(xi)
    np.testing.assert_allclose(moved.sum() * cell, plain, rtol=1e-3)
    np.testing.assert_allclose(plain, g.variance("planar"), rtol=2e-2)
    # the peak moved: the mapped spectrum at A^T xi0 is S(xi0) / |det A|
    xi0 = np.array([[2.0, 1.0]]) * 2.0 / np.sqrt(5.0)
    np.testing.assert_allclose(
        mapped.power_spectrum(xi0 @ a), g.power_spectrum(xi0) / abs(np.linalg.det(a))
    )
    assert mapped.variance("planar") == g.variance("planar")


def test_bad_mappings_name_the_transform():
    for matrix, offset in ((np.zeros((3, 3)), None), (np.eye(4), None), (np.eye(3), [1, 2])):
        with pytest.raises(ValueError, match="^transform:"):
            MappedNoise(GaborNoise(), matrix, offset)
    with pytest.raises(ValueError, match="^transform:"):
        MappedNoise(GaborNoise(), [[1, np.nan], [0, 1]])
    with pytest.raises(ValueError, match="^mode:"):
        MappedNoise(GaborNoise(), np.eye(2)).evaluate(np.zeros((2, 3)), mode="solid")


@pytest.mark.parametrize("mode", ["surface", "solid", "uv"])
def test_renders_evaluate_every_noise_on_the_device_as_evaluate_would(mode):
    # the render's device path (launch on compacted hits) against evaluate on the hits'
    # texture context copied to the host, for every kind of noise object
    sphere = trimesh.creation.icosphere(2)
    v = np.asarray(sphere.vertices) * [1.0, 0.7, 1.2]
    f = np.asarray(sphere.faces)
    uv = 0.5 + 0.4 * v[:, :2]
    cam = frame_mesh(v, 40, 32)
    ray_mesh = mesh.RayMesh(v, f, uvs=uv, device=DEV)
    ctx = raycast.texture_context(ray_mesh, cam)
    hit = ctx["mask"] > 0
    fp = interaction.footprints({k: a[hit] for k, a in ctx.items()}, mode)
    cases = {**noises(), "mapped": MappedNoise(noises()["fractal"], A3, T3)}
    if mode == "uv":
        cases["mapped"] = MappedNoise(noises()["wavelet"], A3[:2, :2], T3[:2])
    for name, noise in cases.items():
        r = render.render_mesh(ray_mesh, noise, cam, mode=mode)
        if mode == "uv":
            want = noise.evaluate(ctx["uv"][hit], footprint=fp, mode="planar", device=DEV)
        else:
            nrm = ctx["n"][hit] if mode == "surface" else None
            want = noise.evaluate(ctx["p"][hit], nrm, footprint=fp, mode=mode, device=DEV)
        got = r.value.ravel()[hit]
        if name == "mapped":
            np.testing.assert_allclose(got, want, atol=2e-5)
        else:
            np.testing.assert_array_equal(got, want, err_msg=name)
        assert want.std() > 0.02, name

"""The complex noise's outputs and the gradient (issue 15): against an exhaustive float64
sum over impulses, finite differences, the Monte-Carlo filter, and their statistics."""

import math

import numpy as np
import pytest
import warp as wp
from gabor_reference import EPS32, reference, ulp32

from warp_kernels import (
    Fractal,
    GaborNoise,
    MappedNoise,
    PerlinNoise,
    WaveletNoise,
    analytic,
    turns,
)
from warp_kernels.noise import (
    OUTPUTS,
    SCALAR_OUTPUTS,
    VECTOR_OUTPUTS,
    EvalContext,
    check_output,
    output_width,
    phasor_output,
)

MODES = ["planar", "solid", "surface"]


def dim_of(mode):
    return 2 if mode == "planar" else 3


def sample(mode, n, rng, scale=2.0, footprint=None):
    """Points (float32-exact float64), unit normals (surface), and footprints of size
    `footprint` (None: unfiltered), tangent to the normals in surface mode."""
    dim = dim_of(mode)
    pts = rng.uniform(-scale, scale, (n, dim)).astype(np.float32).astype(np.float64)
    nrm = None
    if mode == "surface":
        nrm = rng.normal(size=(n, 3))
        nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
        nrm = nrm.astype(np.float32).astype(np.float64)
    fp = None
    if footprint is not None:
        fp = rng.normal(size=(n, dim, 2)) * footprint
        if mode == "surface":
            for i in range(n):
                t1, t2 = analytic.tangent_frame(nrm[i])
                fp[i] = np.stack([t1, t2], 1) @ fp[i, :2]
        fp = fp.astype(np.float32).astype(np.float64)
    return pts, nrm, fp


def evaluate(noise, pts, nrm, fp, mode, output):
    return noise.evaluate(pts, nrm, fp, mode=mode, device="cpu", output=output)


# ---------------------------------------------------------------------------------------
# the interface


def test_output_names_widths_and_errors():
    assert OUTPUTS == SCALAR_OUTPUTS + VECTOR_OUTPUTS
    assert SCALAR_OUTPUTS[0] == "value" and VECTOR_OUTPUTS == ("gradient",)
    assert [output_width("gradient", m) for m in MODES] == [2, 3, 2]
    assert {output_width(o, m) for o in SCALAR_OUTPUTS for m in MODES} == {1}
    g = GaborNoise(seed=1)
    for mode in MODES:
        assert g.outputs(mode) == OUTPUTS
        for o in OUTPUTS:
            check_output(g, o, mode)
    with pytest.raises(ValueError, match="^output:.*'normal'"):
        check_output(g, "normal", "solid")
    with pytest.raises(ValueError, match="^output:"):
        output_width("bump", "solid")
    with pytest.raises(ValueError, match="^mode:"):
        g.outputs("volume")
    p = np.zeros((4, 3))
    with pytest.raises(ValueError, match="^output:"):
        g.evaluate(p, output="Phase", device="cpu")
    with pytest.raises(ValueError, match="^output:"):
        g.launch(EvalContext(wp.zeros(4, dtype=wp.vec3, device="cpu"), device="cpu", output=3))


@pytest.mark.parametrize(
    "noise",
    [
        PerlinNoise(frequency=2.0),
        WaveletNoise(frequency=2.0, tile_size=16),
        Fractal(PerlinNoise(frequency=2.0), octaves=2),
    ],
    ids=["perlin", "wavelet", "fractal_perlin"],
)
def test_value_only_noises_name_output_in_their_errors(noise):
    p = np.zeros((4, 3), dtype=np.float32)
    for mode in ("solid", "surface"):
        assert noise.outputs(mode) == ("value",)
    assert evaluate(noise, p, None, None, "solid", "value").shape == (4,)
    for output in ("phase", "gradient", "intensity"):
        with pytest.raises(ValueError, match=f"^output: .*{output!r}"):
            evaluate(noise, p, None, None, "solid", output)
        with pytest.raises(ValueError, match="^output:"):
            at = EvalContext(wp.array(p, dtype=wp.vec3, device="cpu"), device="cpu", output=output)
            noise.launch(at)
    with pytest.raises(NotImplementedError):
        noise.gradient_variance("solid")


@pytest.mark.parametrize("mode", MODES)
def test_shapes_dtypes_and_empty_input(mode):
    g = GaborNoise(frequency=2.0, seed=2)
    rng = np.random.default_rng(0)
    pts, nrm, fp = sample(mode, 50, rng, footprint=0.05)
    for output in OUTPUTS:
        width = output_width(output, mode)
        shape = (50,) if output != "gradient" else (50, width)
        for footprint in (None, fp):
            v = evaluate(g, pts, nrm, footprint, mode, output)
            assert v.shape == shape and v.dtype == np.float32, output
            assert np.all(np.isfinite(v))
        empty = evaluate(g, pts[:0], None if nrm is None else nrm[:0], None, mode, output)
        assert empty.shape == (0, *shape[1:]) and empty.dtype == np.float32


# ---------------------------------------------------------------------------------------
# the phasor: identities


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("filtered", [False, True])
def test_value_quadrature_and_intensity_make_one_complex_number(mode, filtered):
    """value^2 + quadrature^2 = intensity^2 and the profiles are functions of the phase,
    up to float32 rounding: intensity = sqrt(re^2 + im^2) rounds three times (relative
    error <= 2 eps in intensity^2, 3 eps with its squaring), atan2 to an ulp of pi."""
    g = GaborNoise(frequency=3.0, spectrum="band", direction=(0.3, 0.4, 0.86), seed=4)
    rng = np.random.default_rng(1)
    pts, nrm, fp = sample(mode, 4000, rng, scale=20.0, footprint=0.05 if filtered else None)
    out = {o: evaluate(g, pts, nrm, fp, mode, o).astype(np.float64) for o in SCALAR_OUTPUTS}
    v, q, r, ph = out["value"], out["quadrature"], out["intensity"], out["phase"]
    assert np.all(np.abs(v * v + q * q - r * r) <= 4 * EPS32 * r * r + 1e-30)
    assert np.all((ph > -math.pi) & (ph <= np.float32(math.pi)))
    # the phase's own rounding: two ulps of pi, plus the rounding of v and q against r
    d_phase = 2 * ulp32(math.pi) + 4 * EPS32
    assert np.all(np.abs(r * np.cos(ph) - v) <= r * d_phase + 1e-30)
    assert np.all(np.abs(r * np.sin(ph) - q) <= r * d_phase + 1e-30)
    assert np.all(np.abs(out["sine"] - np.sin(ph)) <= d_phase)
    assert np.all(np.abs(out["sawtooth"] - ph / math.pi) <= 2 * EPS32)
    assert np.array_equal(out["square"], np.where(q >= 0, 1.0, -1.0))
    assert np.all(np.abs(out["sine"]) <= 1.0)
    assert np.mean(r) > 0.5 * math.sqrt(g.variance(mode))  # the noise is not all zero


@wp.kernel
def _sincos_kernel(t: wp.array(dtype=float), out: wp.array(dtype=wp.vec3)):
    tid = wp.tid()
    cs = turns.sincos_turns(t[tid])
    out[tid] = wp.vec3(cs[0], cs[1], turns.cos_turns(t[tid]))


def test_sincos_in_turns_is_accurate_and_its_cosine_is_the_values():
    """(cos, sin)(2 pi t) within 2.5e-7 of float64 over many turns, the cosine bit for bit
    the value kernels' cos_turns (so Re z is the value's number)."""
    t = np.concatenate(
        [np.linspace(-3.0, 3.0, 200_001), np.random.default_rng(0).uniform(-50, 50, 100_000)]
    ).astype(np.float32)
    out = wp.empty(len(t), dtype=wp.vec3, device="cpu")
    wp.launch(_sincos_kernel, len(t), [wp.array(t, device="cpu")], [out], device="cpu")
    cs = out.numpy().astype(np.float64)
    # reduced as the kernel reduces (t - rint(t) is exact in float32 here)
    a = (t - np.rint(t)).astype(np.float64)
    assert np.abs(cs[:, 0] - np.cos(2 * math.pi * a)).max() < 2.5e-7
    assert np.abs(cs[:, 1] - np.sin(2 * math.pi * a)).max() < 2.5e-7
    assert np.array_equal(cs[:, 0], cs[:, 2])


def test_the_phasor_of_zero_is_phase_zero():
    z = np.zeros(3, dtype=np.float32)
    re = np.array([0.0, -1.0, -1.0], dtype=np.float32)
    im = np.array([0.0, -0.0, 0.0], dtype=np.float32)
    assert phasor_output(z, z, "phase").tolist() == [0.0, 0.0, 0.0]
    assert phasor_output(z, z, "sine").tolist() == [0.0, 0.0, 0.0]
    assert phasor_output(z, z, "square").tolist() == [1.0, 1.0, 1.0]
    ph = phasor_output(re, im, "phase")
    assert ph[0] == 0.0 and ph[1] == np.float32(math.pi) and ph[2] == np.float32(math.pi)


# ---------------------------------------------------------------------------------------
# the complex noise and the gradient against the exhaustive float64 sum


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("filtered", [False, True])
def test_complex_noise_and_gradient_match_the_exhaustive_sum(mode, filtered):
    """Re z, Im z and the gradient against the float64 sum over every impulse with the
    kernels' truncation, to a tolerance derived from float32 rounding: each term's phase
    2 pi omega'.d carries the rounding of d (2 ulps of the coordinates' size), each
    product a few eps. A kernel right on its support's edge may be kept by one and cut
    by the other (q <= q_max decided in float32 and float64): such points, rare, stay
    within two kernels' worth (`edge`)."""
    g = GaborNoise(frequency=2.0, spectrum="isotropic", seed=11)
    rng = np.random.default_rng(2)
    n = 120
    # footprints a fair part of a wavelength wide, short of where the kernels fade them out
    pts, nrm, fp = sample(mode, n, rng, scale=2.0, footprint=0.08 if filtered else None)
    got = {o: evaluate(g, pts, nrm, fp, mode, o) for o in ("value", "quadrature", "gradient")}
    delta = 2 * ulp32(4.0 + g.radius)
    ratio = np.zeros((n, 3))
    worst = np.zeros((n, 3))
    for i in range(n):
        nv = None if nrm is None else nrm[i]
        ref = reference(g, pts[i], mode, nv, None if fp is None else fp[i], reach=3)
        rel = 2 * math.pi * ref.max_freq * delta + 8 * EPS32
        tol = 2 * ref.abs_sum * rel + 1e-6
        tol_g = 2 * ref.grad_abs_sum * rel + 1e-5
        edge = 2 * g.truncation * (1 + 2 * math.pi * ref.max_freq + 1 / g.radius)
        for j, (o, want, t) in enumerate(
            [
                ("value", ref.z.real, tol),
                ("quadrature", ref.z.imag, tol),
                ("gradient", ref.gradient, tol_g),
            ]
        ):
            err = np.max(np.abs(got[o][i].astype(np.float64) - want))
            ratio[i, j] = err / t
            worst[i, j] = err / edge
    assert np.mean(ratio <= 1.0, axis=0).min() >= 0.98, np.mean(ratio <= 1.0, axis=0)
    assert worst.max() <= 1.0
    # the tolerance is not vacuous: the outputs are of order sigma, the errors far below
    assert np.median(ratio) < 0.1
    assert np.std(got["value"]) > 0.3 * math.sqrt(g.variance(mode))


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("filtered", [False, True])
def test_reference_gradient_is_the_derivative_of_the_reference_value(mode, filtered):
    """The analytic gradient of each (filtered) term against central differences of the
    untruncated float64 sum: error O(h^2) (third derivative h^2 / 6) plus rounding."""
    g = GaborNoise(frequency=2.0, spectrum="anisotropic", direction=(0.6, 0.8, 0.0), seed=3)
    rng = np.random.default_rng(3)
    pts, nrm, fp = sample(mode, 6, rng, footprint=0.08 if filtered else None)
    h = 1e-4
    for i in range(len(pts)):
        nv = None if nrm is None else nrm[i]
        J = None if fp is None else fp[i]
        ref = reference(g, pts[i], mode, nv, J, truncate=False, reach=3)
        axes = np.eye(dim_of(mode)) if mode != "surface" else np.stack(analytic.tangent_frame(nv))
        for k, e in enumerate(axes):
            plus = reference(g, pts[i] + h * e, mode, nv, J, truncate=False, reach=3).z.real
            minus = reference(g, pts[i] - h * e, mode, nv, J, truncate=False, reach=3).z.real
            fd = (plus - minus) / (2 * h)
            tol = ref.third * h * h / 6 * 2 + 1e-9 * ref.abs_sum / h
            assert abs(fd - ref.gradient[k]) <= tol, (i, k, fd, ref.gradient[k], tol)


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("filtered", [False, True])
def test_gradient_matches_finite_differences_of_the_value(mode, filtered):
    """The kernels' gradient against central differences of the kernels' own float32
    values. With t = 1e-6 a kernel cut between x - h and x + h jumps by at most t; the
    difference's error is then |v'''| h^2 / 6 + (value rounding + t) / h."""
    g = GaborNoise(frequency=2.0, impulses=12.0, truncation=1e-6, seed=21)
    rng = np.random.default_rng(4)
    n = 400
    pts, nrm, fp = sample(mode, n, rng, footprint=0.06 if filtered else None)
    grad = evaluate(g, pts, nrm, fp, mode, "gradient").astype(np.float64)
    h = 2e-3
    if mode == "surface":
        frames = analytic.tangent_frames(nrm)
    sigma = math.sqrt(g.variance(mode))
    # bounds of the value's size and third derivative from the impulse sums: the value
    # sum's |terms| is a few sigma, each term's k^3 ~ (2 pi F + 3 / sqrt p)^3
    p = analytic.envelope_variance(g.a)
    k3 = (2 * math.pi * g.frequency + 3 / math.sqrt(p)) ** 3
    scale = 8 * sigma
    tol = scale * k3 * h * h / 6 + (scale * 8 * EPS32 + 4 * ulp32(4.0) * scale + 16 * 1e-6) / h
    for k in range(grad.shape[1]):
        e = frames[k] if mode == "surface" else np.eye(dim_of(mode))[k]
        plus = evaluate(g, pts + h * e, nrm, fp, mode, "value").astype(np.float64)
        minus = evaluate(g, pts - h * e, nrm, fp, mode, "value").astype(np.float64)
        fd = (plus - minus) / (2 * h)
        err = np.abs(fd - grad[:, k])
        assert np.all(err <= tol), (k, err.max(), tol)
        # and far better than that bound on most points
        assert np.median(err) < 0.1 * tol
    assert np.sqrt(np.mean(np.sum(grad * grad, axis=1))) > 0.3 * math.sqrt(
        g.gradient_variance(mode)
    )


@pytest.mark.parametrize("mode", MODES)
def test_filtered_gradient_is_the_monte_carlo_filtered_gradient(mode):
    """The gradient of the filtered value is the filter applied to the unfiltered
    gradient: the mean of grad n(x + J z), z ~ N(0, I2), within its standard error (and
    the truncation's bias: filtering the cut kernels is not cutting the filtered ones,
    below t per kernel with t = 1e-4)."""
    g = GaborNoise(frequency=2.0, impulses=8.0, truncation=1e-4, seed=6)
    rng = np.random.default_rng(5)
    n, samples = 12, 20_000
    pts, nrm, fp = sample(mode, n, rng, footprint=0.1)
    want = evaluate(g, pts, nrm, fp, mode, "gradient").astype(np.float64)
    z = rng.normal(size=(n, samples, 2))
    off = np.einsum("nij,nsj->nsi", fp, z)
    mc_pts = (pts[:, None, :] + off).reshape(n * samples, -1)
    mc_nrm = None if nrm is None else np.repeat(nrm, samples, axis=0)
    # in surface mode the offsets lie in the tangent plane: the same frame at every sample
    gs = evaluate(g, mc_pts, mc_nrm, None, mode, "gradient").astype(np.float64)
    gs = gs.reshape(n, samples, -1)
    mean = gs.mean(axis=1)
    se = gs.std(axis=1) / math.sqrt(samples)
    bias = 8 * g.impulses * g.truncation * (2 * math.pi * g.frequency + 1 / g.radius)
    assert np.all(np.abs(mean - want) <= 5 * se + bias), np.max(np.abs(mean - want) / se)
    # the filter did something: the filtered gradient is smaller than the unfiltered one
    unf = evaluate(g, pts, nrm, None, mode, "gradient")
    assert np.mean(np.sum(want**2, 1)) < np.mean(np.sum(unf.astype(np.float64) ** 2, 1))


# ---------------------------------------------------------------------------------------
# the filtered complex noise against the Monte-Carlo filter


def tail_mass(g, mode, gradient=False):
    """lambda int_{|x|^2 > p q_max} e(x) dx, e = exp(-|x|^2 / 2p) the kernels' envelope
    (for the gradient e (|x| / p + 2 pi |omega|_max), a bound on a term's gradient, plus
    the cut's jump t over the support's boundary), by a radial quadrature: the expected
    sum over the impulses of what the cut at t removes from one kernel, so also of what
    it removes from one filtered kernel (c <= kappa, and kappa exp(-x^T C^-1 x / 2) holds
    the envelope's mass, its tail beyond the same q_max). Surface mode slices the 3D
    noise: its impulses are the solid ones."""
    dim = 3 if mode != "planar" else 2
    p = analytic.envelope_variance(g.a)
    r0 = math.sqrt(-2.0 * math.log(g.truncation) * p)
    r = np.linspace(r0, r0 + 12.0 * math.sqrt(p), 4001)
    f = np.exp(-r * r / (2.0 * p)) * (2.0 * math.pi * r if dim == 2 else 4.0 * math.pi * r * r)
    if gradient:
        f = f * (r / p + 2.0 * math.pi * g.frequency)  # isotropic spectra: |omega| = F
    mass = float(np.sum(0.5 * (f[1:] + f[:-1]) * np.diff(r)))
    if gradient:
        # and the cut's jump, e = t on the support's boundary, which moving x crosses
        mass += g.truncation * (2.0 * math.pi * r0 if dim == 2 else 4.0 * math.pi * r0 * r0)
    return g.lam(dim) * mass


def footprint_samples(pts, fp, samples, rng):
    """x + J s for s ~ N(0, I2): (n, samples, d), the filter's own distribution."""
    s = rng.normal(size=(len(pts), samples, 2))
    return pts[:, None, :] + np.einsum("nij,nsj->nsi", fp, s)


def evaluate_samples(g, q, nrm, mode, output):
    """Unfiltered `output` at sample points q (n, samples, d), each row with its point's
    normal: (n, samples) float64 (complex128 for output="complex")."""
    n, samples, _ = q.shape
    flat = q.reshape(n * samples, -1)
    nrm_s = None if nrm is None else np.repeat(nrm, samples, axis=0)
    if output == "complex":
        z = g.evaluate_complex(flat, nrm_s, None, mode=mode, device="cpu").astype(np.float64)
        return (z[:, 0] + 1j * z[:, 1]).reshape(n, samples)
    return evaluate(g, flat, nrm_s, None, mode, output).astype(np.float64).reshape(n, samples)


@pytest.mark.parametrize("mode", MODES)
def test_filtered_complex_noise_is_the_monte_carlo_filtered_complex_noise(mode):
    """The filtered z (value + i quadrature) against the mean of the unfiltered z over
    x + J s, s ~ N(0, I2), footprints from a tenth of a wavelength to one. Each of Re and
    Im within 5 of its mean's standard errors (estimated from its own samples: 2 x 40
    comparisons a mode, a false alarm about 1e-5), plus the truncation's share (what the
    cut removes from the kernels the samples see and from the filtered kernels: 2 x
    `tail_mass` expected, allowed 10 times over, with t = 1e-5 far below the standard
    error), the fade of footprints whose filtered noise falls to 2 t (10 t sigma) and
    the float32 rounding of the samples (a few eps of the terms' sum, the points'
    rounding times the gradient). Intensity and phase follow from the bound on
    |dz| = |F z - mean|: ||F z| - |mean|| <= |dz| and |arg F z - arg mean| <= asin(|dz| /
    |mean|). Each footprint size must show that the unfiltered z would fail the test, and
    where the filter leaves energy (variance ratio > 0.05), that z = 0 would."""
    g = GaborNoise(frequency=2.0, impulses=16.0, truncation=1e-5, seed=31)
    rng = np.random.default_rng({"planar": 21, "solid": 22, "surface": 23}[mode])
    wavelength = 1.0 / g.frequency
    sigma = math.sqrt(g.variance(mode))
    p = analytic.envelope_variance(g.a)
    k = 2 * math.pi * g.frequency + 3 / math.sqrt(p)  # a term's gradient over its size
    count, samples = 8, 20_000
    for scale in [0.1, 0.25, 0.5, 0.75, 1.0]:
        pts, nrm, fp = sample(mode, count, rng, scale=8.0, footprint=scale * wavelength)
        want = g.evaluate_complex(pts, nrm, fp, mode=mode, device="cpu").astype(np.float64)
        zs = evaluate_samples(g, footprint_samples(pts, fp, samples, rng), nrm, mode, "complex")
        mean = zs.mean(axis=1)
        se = np.stack([zs.real.std(axis=1), zs.imag.std(axis=1)], 1) / math.sqrt(samples)
        rounding = 8 * sigma * (8 * EPS32 + k * ulp32(8.0 + 5 * scale * wavelength))
        bias = 10 * 2 * tail_mass(g, mode) + 10 * g.truncation * sigma + rounding
        tol = 5 * se + bias
        err = np.abs(want - np.stack([mean.real, mean.imag], 1))
        assert np.all(err <= tol), (scale, err / tol)
        # the outputs read off z: intensity and phase within what |dz| allows
        dz = np.hypot(tol[:, 0], tol[:, 1])
        r = evaluate(g, pts, nrm, fp, mode, "intensity").astype(np.float64)
        assert np.all(np.abs(r - np.abs(mean)) <= dz + 4 * EPS32 * r), scale
        ph = evaluate(g, pts, nrm, fp, mode, "phase").astype(np.float64)
        ok = np.abs(mean) > 2 * dz
        d_phase = np.abs(np.angle(np.exp(1j * (ph - np.angle(mean)))))
        # (plus atan2's own rounding in float32: two ulps of pi)
        bound = np.arcsin(dz[ok] / np.abs(mean[ok])) + 2 * ulp32(math.pi)
        assert np.all(d_phase[ok] <= bound), scale
        # the test has power: the unfiltered z fails it, and so does 0 where energy is left
        unf = g.evaluate_complex(pts, nrm, None, mode=mode, device="cpu").astype(np.float64)
        assert np.max(np.abs(unf - np.stack([mean.real, mean.imag], 1)) / tol) > 2, scale
        ratio = max(g.filtered_variance_ratio(J, mode) for J in fp)
        if ratio > 0.05:
            assert np.max(np.abs(np.stack([mean.real, mean.imag], 1)) / tol) > 2, scale


@pytest.mark.parametrize("mode", MODES)
def test_filtered_gradient_is_the_derivative_of_the_monte_carlo_filtered_value(mode):
    """The filtered gradient against central differences, along the axes (the tangent
    frame in surface mode), of the Monte-Carlo filtered value m(x) = mean_s n(x + J s):
    the value kernels only, no gradient kernel. m(x + h e) - m(x - h e) takes the same s
    on both sides, so the difference's standard error is that of its per-sample
    differences. Tolerance: 5 of those standard errors (at most 72 comparisons a mode), the
    difference's own error |m'''| h^2 / 6 (|m'''| <= sup |n'''|, bounded by 8 sigma k^3
    as in test_gradient_matches_finite_differences_of_the_value), the truncation's share
    of the gradient (2 x tail_mass(gradient=True), 10 times over), and float32 rounding:
    of the shifted points (an ulp of |x| over 2 h times the gradient's bound 8 sigma k)
    and of the values (8 eps of 8 sigma over h)."""
    g = GaborNoise(frequency=2.0, impulses=16.0, truncation=1e-5, seed=33)
    rng = np.random.default_rng({"planar": 24, "solid": 25, "surface": 26}[mode])
    n, samples, h = 12, 20_000, 1e-3
    sigma = math.sqrt(g.variance(mode))
    p = analytic.envelope_variance(g.a)
    k = 2 * math.pi * g.frequency + 3 / math.sqrt(p)
    for scale in [0.1, 0.3]:  # footprint sigma in wavelengths
        pts, nrm, fp = sample(mode, n, rng, footprint=scale / g.frequency)
        want = evaluate(g, pts, nrm, fp, mode, "gradient").astype(np.float64)
        unf = evaluate(g, pts, nrm, None, mode, "gradient").astype(np.float64)
        q = footprint_samples(pts, fp, samples, rng)
        x_max = float(np.abs(q).max()) + h
        bias = (
            8 * sigma * k**3 * h * h / 6
            + 10 * 2 * tail_mass(g, mode, gradient=True)
            + 8 * sigma * k * ulp32(x_max) / (2 * h)
            + 8 * sigma * 8 * EPS32 / h
        )
        if mode == "surface":
            axes = analytic.tangent_frames(nrm)
        else:
            axes = [np.tile(e, (n, 1)) for e in np.eye(dim_of(mode))]
        unfiltered_fails = 0.0
        for j, e in enumerate(axes):
            plus = evaluate_samples(g, q + h * e[:, None, :], nrm, mode, "value")
            minus = evaluate_samples(g, q - h * e[:, None, :], nrm, mode, "value")
            d = (plus - minus) / (2 * h)
            fd, se = d.mean(axis=1), d.std(axis=1) / math.sqrt(samples)
            err = np.abs(fd - want[:, j])
            tol = 5 * se + bias
            assert np.all(err <= tol), (scale, j, err / tol, bias)
            unfiltered_fails = max(unfiltered_fails, np.max(np.abs(fd - unf[:, j]) / tol))
        # the test has power: the unfiltered gradient fails it
        assert unfiltered_fails > 2, (scale, unfiltered_fails)


# ---------------------------------------------------------------------------------------
# statistics


def grid_points(mode, spacing, count, rng):
    """Points on a grid `spacing` apart (> 2 r: no impulse is shared, so the values are
    independent), jittered, and random normals."""
    dim = dim_of(mode)
    side = int(math.ceil(count ** (1.0 / dim)))
    axes = [np.arange(side) * spacing] * dim
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, dim)[:count]
    pts = pts + rng.uniform(0, spacing, (1, dim))
    nrm = rng.normal(size=(count, 3)) if mode == "surface" else None
    return pts, nrm


def ks_statistic(x, cdf):
    x = np.sort(x)
    n = len(x)
    c = cdf(x)
    return max(np.max(np.arange(1, n + 1) / n - c), np.max(c - np.arange(n) / n))


# Kolmogorov's distribution: P(sqrt(n) D > 1.95) = 0.001
KS_CRITICAL = 1.95


@pytest.mark.parametrize("mode", MODES)
def test_dense_noise_has_uniform_phase_and_rayleigh_intensity(mode):
    """With many impulses per kernel (CLT) z is a circular complex Gaussian: arg z uniform
    on (-pi, pi], |z| Rayleigh with sigma^2 the (truncated) variance, Re z and Im z
    uncorrelated with the same variance."""
    g = GaborNoise(frequency=2.0, impulses=128.0, seed=9)
    rng = np.random.default_rng(6)
    n = 4000
    pts, nrm = grid_points(mode, 2.2 * g.radius, n, rng)
    ph = evaluate(g, pts, nrm, None, mode, "phase").astype(np.float64)
    r = evaluate(g, pts, nrm, None, mode, "intensity").astype(np.float64)
    v = evaluate(g, pts, nrm, None, mode, "value").astype(np.float64)
    q = evaluate(g, pts, nrm, None, mode, "quadrature").astype(np.float64)
    var = g.variance(mode, truncated=True)
    crit = KS_CRITICAL / math.sqrt(n)
    assert ks_statistic(ph, lambda x: (x + math.pi) / (2 * math.pi)) < crit
    assert ks_statistic(r, lambda x: 1 - np.exp(-x * x / (2 * var))) < crit
    # the variance of q is var within 5 standard errors (sqrt(2 / n) for a Gaussian)
    assert abs(np.mean(q * q) / var - 1) < 5 * math.sqrt(2 / n)
    assert abs(np.mean(v * v) / var - 1) < 5 * math.sqrt(2 / n)
    assert abs(np.mean(v * q)) / var < 5 / math.sqrt(n)


@pytest.mark.parametrize("mode", MODES)
def test_filtering_keeps_the_phase_uniform_and_fades_the_intensity(mode):
    """The filtered phase is arg of the filtered sum: still uniform (the phases are
    independent and uniform, so z exp(i alpha) has the law of z); the intensity's mean
    square is 2 sigma^2 times the filtered variance ratio (Re and Im each lose it). In
    surface mode each point's footprint is the same 2x2 one in its own tangent frame:
    for the isotropic spectrum the ratio depends on J^T J only, the same at every point."""
    g = GaborNoise(frequency=2.0, impulses=128.0, seed=19)
    rng = np.random.default_rng(12)
    n = 4000
    pts, nrm = grid_points(mode, 2.2 * g.radius, n, rng)
    dim = dim_of(mode)
    J = (np.array([[1.0, 0.3], [0.0, 0.8], [0.2, -0.4]])[:dim] * 0.25) / g.frequency
    fp = np.tile(J, (n, 1, 1))
    if mode == "surface":
        t1, t2 = analytic.tangent_frames(nrm)
        fp = np.stack([t1, t2], axis=2) @ J[:2]  # (n, 3, 2), columns in the tangent plane
    # (the ratio's quadrature over directions is rotation invariant to ~1e-4)
    ratios = [g.filtered_variance_ratio(fp[i], mode) for i in range(0, n, 397)]
    assert np.ptp(ratios) < 1e-3 * np.max(ratios)
    ph = evaluate(g, pts, nrm, fp, mode, "phase").astype(np.float64)
    r = evaluate(g, pts, nrm, fp, mode, "intensity").astype(np.float64)
    ratio = float(np.mean(ratios))
    assert 0.05 < ratio < 0.8  # the filter matters
    assert ks_statistic(ph, lambda x: (x + math.pi) / (2 * math.pi)) < KS_CRITICAL / math.sqrt(n)
    want = 2 * g.variance(mode, truncated=True) * ratio
    # |z|^2 / (2 sigma_f^2) is exponential (CLT): relative standard error 1 / sqrt(n); the
    # cut kernels' filtering differs from the untruncated ratio by a few per cent
    assert np.mean(r * r) == pytest.approx(want, rel=5 / math.sqrt(n) + 0.04)


@pytest.mark.parametrize(
    "mode, spectrum",
    [
        ("solid", "isotropic"),
        ("solid", "anisotropic"),
        ("solid", "band"),
        ("solid", "spread"),
        ("solid", "hybrid"),
        ("planar", "isotropic"),
        ("planar", "spread"),
        ("planar", "hybrid"),
        ("surface", "isotropic"),
        ("surface", "anisotropic"),
    ],
)
def test_gradient_variance_matches_the_sample_mean(mode, spectrum):
    g = GaborNoise(frequency=2.0, spectrum=spectrum, direction=(0.3, 0.5, 0.81), angle=0.7, seed=12)
    rng = np.random.default_rng(7)
    n = 6000
    pts, nrm = grid_points(mode, 2.2 * g.radius, n, rng)
    grad = evaluate(g, pts, nrm, None, mode, "gradient").astype(np.float64)
    g2 = np.sum(grad * grad, axis=1)
    se = g2.std() / math.sqrt(n)
    want = g.gradient_variance(mode, truncated=True)
    assert abs(g2.mean() - want) < 5 * se, (g2.mean(), want, se)
    # the cut costs energy: the untruncated figure is larger
    assert g.gradient_variance(mode) > want


@pytest.mark.parametrize(
    "mode, spectrum",
    [
        ("solid", "anisotropic"),
        ("solid", "hybrid"),
        ("planar", "spread"),
        ("planar", "anisotropic"),
    ],
)
def test_gradient_covariance_matches_the_sample_covariance(mode, spectrum):
    """E[grad grad^T] entry by entry (what MappedNoise maps with A^T . A), within five
    standard errors of each entry's sample mean."""
    g = GaborNoise(frequency=2.0, spectrum=spectrum, direction=(0.3, 0.5, 0.81), angle=0.7, seed=15)
    rng = np.random.default_rng(13)
    n = 6000
    pts, _ = grid_points(mode, 2.2 * g.radius, n, rng)
    grad = evaluate(g, pts, None, None, mode, "gradient").astype(np.float64)
    outer = grad[:, :, None] * grad[:, None, :]
    se = outer.std(axis=0) / math.sqrt(n)
    want = g.gradient_covariance(mode, truncated=True)
    assert np.all(np.abs(outer.mean(axis=0) - want) < 5 * se + 1e-9), (outer.mean(0), want)
    # anisotropic spectra make it so: the largest and smallest eigenvalues differ
    w = np.linalg.eigvalsh(want)
    assert w[-1] > 2 * w[0]


@pytest.mark.parametrize("spectrum", ["isotropic", "anisotropic", "band", "spread", "hybrid"])
def test_gradient_variance_is_the_spectrum_integral(spectrum):
    """E|grad n|^2 = 4 pi^2 int |xi|^2 S(xi) dxi, S of Eqns 9, 12, on a planar grid."""
    g = GaborNoise(frequency=2.0, spectrum=spectrum, direction=(0.6, 0.8, 0.0), angle=0.6)
    lim = 2.0 * g.frequency * 2 ** (0.5 * g.band) + 4 * g.a
    k = np.linspace(-lim, lim, 161)
    step = k[1] - k[0]
    xi = np.stack(np.meshgrid(k, k, indexing="ij"), -1).reshape(-1, 2)
    s = g.power_spectrum(xi)
    integral = 4 * math.pi**2 * np.sum(np.sum(xi * xi, 1) * s) * step * step
    assert integral == pytest.approx(g.gradient_variance("planar"), rel=2e-3)


def test_omega_second_moment_matches_the_quadrature():
    for dim in (2, 3):
        for spectrum in analytic.SPECTRA:
            args = (dim, spectrum, 2.0, (0.3, 0.5, 0.81), 0.7, 1.5)
            om = analytic.omega_quadrature(*args, count=128)
            want = om.T @ om / len(om)
            got = analytic.omega_second_moment(*args)
            np.testing.assert_allclose(got, want, atol=2e-3 * 4.0, err_msg=(dim, spectrum))


def test_chi_cdf_matches_closed_forms():
    for k in (0.3, 1.0, 2.4477):
        assert analytic.chi_cdf(k, 2) == pytest.approx(1 - math.exp(-k * k / 2))
        assert analytic.chi_cdf(k, 4) == pytest.approx(1 - math.exp(-k * k / 2) * (1 + k * k / 2))
        for dim in (1, 2, 3):
            t = math.exp(-k * k / 4)
            assert analytic.chi_cdf(k, dim) == pytest.approx(analytic.truncation_loss(t, dim))


# ---------------------------------------------------------------------------------------
# octave sums and mappings


@pytest.mark.parametrize("mode", MODES)
def test_fractal_outputs_are_those_of_the_complex_sum(mode):
    g = GaborNoise(frequency=2.0, impulses=8.0, seed=5)
    f = Fractal(g, octaves=3, gain=0.6)
    assert f.outputs(mode) == OUTPUTS
    rng = np.random.default_rng(8)
    pts, nrm, fp = sample(mode, 500, rng, footprint=0.03)
    re = sum(
        0.6**k * evaluate(o, pts, nrm, fp, mode, "value").astype(np.float64)
        for k, o in enumerate(f.layers)
    )
    im = sum(
        0.6**k * evaluate(o, pts, nrm, fp, mode, "quadrature").astype(np.float64)
        for k, o in enumerate(f.layers)
    )
    gr = sum(
        0.6**k * evaluate(o, pts, nrm, fp, mode, "gradient").astype(np.float64)
        for k, o in enumerate(f.layers)
    )
    for output in SCALAR_OUTPUTS:
        want = phasor_output(re.astype(np.float32), im.astype(np.float32), output)
        np.testing.assert_array_equal(evaluate(f, pts, nrm, fp, mode, output), want)
    np.testing.assert_array_equal(
        evaluate(f, pts, nrm, fp, mode, "gradient"), gr.astype(np.float32)
    )
    want = sum(0.36**k * o.gradient_variance(mode) for k, o in enumerate(f.layers))
    assert f.gradient_variance(mode) == pytest.approx(want)


def difference_error(g, mode, h, x_max):
    """A bound on |central difference - derivative| of GaborNoise g's float32 value, as
    test_gradient_matches_finite_differences_of_the_value derives it: the value's third
    derivative (its impulse sum's |terms| ~ 8 sigma, each term's k^3 with
    k = 2 pi F + 3 / sqrt p) times h^2 / 6; the rounding of the values (8 eps of 8 sigma)
    and of the points x +- h e (an ulp of |x| times the gradient's bound 8 sigma k) over
    2 h; and kernels cut between x - h and x + h (a jump <= t each, 16 of them) over 2 h."""
    scale = 8 * math.sqrt(g.variance(mode))
    k = 2 * math.pi * g.frequency + 3 / math.sqrt(analytic.envelope_variance(g.a))
    rounding = 2 * scale * 8 * EPS32 + scale * k * ulp32(x_max) + 16 * g.truncation
    return scale * k**3 * h * h / 6 + rounding / (2 * h)


def fractal_sum(f, pts, nrm, fp, mode, output):
    """sum_k gain^k (octave k's `output`) in float64, each octave evaluated on its own."""
    return sum(
        f.gain**k * evaluate(o, pts, nrm, fp, mode, output).astype(np.float64)
        for k, o in enumerate(f.layers)
    )


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("filtered", [False, True])
def test_fractal_gradient_matches_finite_differences_of_its_value(mode, filtered):
    """The octave sum's gradient against central differences of its own value: the
    error bound is each octave's (`difference_error`) weighted by gain^k, plus the sum's
    one rounding to float32 (half an ulp of a value bounded by sum_k gain^k 8 sigma_k)
    over 2 h; most points must be far inside it."""
    base = GaborNoise(frequency=1.0, impulses=12.0, truncation=1e-6, seed=41)
    f = Fractal(base, octaves=3, lacunarity=2.0, gain=0.5)
    rng = np.random.default_rng(15)
    n, h = 400, 1e-3
    pts, nrm, fp = sample(mode, n, rng, footprint=0.06 if filtered else None)
    grad = evaluate(f, pts, nrm, fp, mode, "gradient").astype(np.float64)
    x_max = float(np.abs(pts).max()) + h
    value_bound = sum(f.gain**k * 8 * math.sqrt(o.variance(mode)) for k, o in enumerate(f.layers))
    tol = sum(f.gain**k * difference_error(o, mode, h, x_max) for k, o in enumerate(f.layers))
    tol += EPS32 * value_bound / (2 * h)
    if mode == "surface":
        axes = analytic.tangent_frames(nrm)
    else:
        axes = [np.tile(e, (n, 1)) for e in np.eye(dim_of(mode))]
    for j, e in enumerate(axes):
        plus = evaluate(f, pts + h * e, nrm, fp, mode, "value").astype(np.float64)
        minus = evaluate(f, pts - h * e, nrm, fp, mode, "value").astype(np.float64)
        err = np.abs((plus - minus) / (2 * h) - grad[:, j])
        assert np.all(err <= tol), (j, err.max(), tol)
        assert np.median(err) < 0.1 * tol
    # the gradient is of the size the octaves give it: not all zero, not octave 0's
    first = evaluate(f.layers[0], pts, nrm, fp, mode, "gradient").astype(np.float64)
    rms = math.sqrt(np.mean(np.sum(grad * grad, axis=1)))
    assert rms > 0.3 * math.sqrt(f.gradient_variance(mode))
    assert rms > 1.2 * math.sqrt(np.mean(np.sum(first * first, axis=1)))


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("filtered", [False, True])
def test_fractal_phasor_outputs_from_the_octaves_value_and_quadrature(mode, filtered):
    """The octave sum's outputs against numpy's reading of z = sum_k gain^k (value_k +
    i quadrature_k), the octaves evaluated on their own: intensity np.hypot(re, im),
    phase np.arctan2(im, re) (the branch cut at -pi put at +pi), sine im / |z|, square
    the sign of im (+1 at 0), sawtooth phase / pi. Tolerances from float32 rounding: z
    rounds once to float32 (eps / 2 of each part, so of |z| and eps / 2 of the angle),
    then |z| rounds three times (sqrt(re^2 + im^2): 2 eps in all), atan2 to two ulps of
    pi; a phase next to the cut may land on its other side (compared modulo 2 pi)."""
    g = GaborNoise(
        frequency=1.5, impulses=10.0, spectrum="band", direction=(0.3, 0.4, 0.86), seed=43
    )
    f = Fractal(g, octaves=3, lacunarity=1.9, gain=0.6)
    rng = np.random.default_rng(16)
    pts, nrm, fp = sample(mode, 3000, rng, scale=20.0, footprint=0.05 if filtered else None)
    re = fractal_sum(f, pts, nrm, fp, mode, "value")
    im = fractal_sum(f, pts, nrm, fp, mode, "quadrature")
    r = np.hypot(re, im)
    phase = np.arctan2(im, re)
    got = {o: evaluate(f, pts, nrm, fp, mode, o).astype(np.float64) for o in SCALAR_OUTPUTS}
    # the parts: the same float64 sums, rounded once
    assert np.all(np.abs(got["value"] - re) <= 0.5 * EPS32 * np.abs(re))
    assert np.all(np.abs(got["quadrature"] - im) <= 0.5 * EPS32 * np.abs(im))
    assert np.all(np.abs(got["intensity"] - r) <= 2.5 * EPS32 * r)
    d_phase = 2 * ulp32(math.pi) + EPS32
    assert np.all((got["phase"] > -math.pi) & (got["phase"] <= np.float32(math.pi)))
    assert np.all(np.abs(np.angle(np.exp(1j * (got["phase"] - phase)))) <= d_phase)
    assert np.all(np.abs(got["sine"] - im / r) <= 3 * EPS32)
    assert np.array_equal(got["square"], np.where(im >= 0, 1.0, -1.0))
    saw = got["sawtooth"] - phase / math.pi
    assert np.all(np.abs(saw - 2 * np.round(saw / 2)) <= d_phase / math.pi + EPS32)
    assert np.all((got["sawtooth"] > -1) & (got["sawtooth"] <= 1))
    # the sum is not one octave's: the phase of the sum differs from octave 0's
    ph0 = evaluate(f.layers[0], pts, nrm, fp, mode, "phase").astype(np.float64)
    assert np.median(np.abs(np.angle(np.exp(1j * (ph0 - phase))))) > 0.1
    assert np.mean(r) > 0.5 * math.sqrt(f.variance(mode))


@pytest.mark.parametrize(
    "mode, spectrum",
    [("solid", "isotropic"), ("planar", "anisotropic"), ("surface", "isotropic")],
)
def test_fractal_gradient_variance_matches_the_sample_mean(mode, spectrum):
    """Fractal.gradient_variance (sum_k gain^(2k) E|grad_k|^2: independent octaves)
    against the mean of |grad|^2 over points farther apart than twice the widest octave's
    radius (independent values), within 5 standard errors of that mean."""
    base = GaborNoise(frequency=1.0, spectrum=spectrum, direction=(0.3, 0.5, 0.81), seed=45)
    f = Fractal(base, octaves=3, lacunarity=2.0, gain=0.7)
    rng = np.random.default_rng(17)
    n = 6000
    pts, nrm = grid_points(mode, 2.2 * max(o.radius for o in f.layers), n, rng)
    grad = evaluate(f, pts, nrm, None, mode, "gradient").astype(np.float64)
    g2 = np.sum(grad * grad, axis=1)
    se = g2.std() / math.sqrt(n)
    want = f.gradient_variance(mode, truncated=True)
    assert abs(g2.mean() - want) < 5 * se, (g2.mean(), want, se)
    # the high octaves carry most of it: the first octave alone is far below
    assert f.layers[0].gradient_variance(mode, truncated=True) < 0.5 * want


A3 = np.array([[1.1, 0.2, 0.0], [0.0, 0.9, 0.1], [0.1, 0.0, 1.3]])
T3 = np.array([0.3, -1.0, 2.0])
A2 = np.array([[1.2, 0.3], [-0.2, 0.8]])


@pytest.mark.parametrize("mode", MODES)
def test_mapped_gradient_is_the_chain_rule(mode):
    """MappedNoise's gradient against central differences of its own value, along the
    object's axes (solid, planar) or the object's tangent frame (surface)."""
    g = GaborNoise(frequency=2.0, impulses=12.0, truncation=1e-6, seed=14)
    a, t = (A2, T3[:2]) if mode == "planar" else (A3, T3)
    m = MappedNoise(g, a, t)
    assert m.outputs(mode) == OUTPUTS
    rng = np.random.default_rng(9)
    pts, nrm, _ = sample(mode, 300, rng)
    grad = evaluate(m, pts, nrm, None, mode, "gradient").astype(np.float64)
    h = 1e-3
    frames = analytic.tangent_frames(nrm) if mode == "surface" else None
    scale = 8 * math.sqrt(g.variance(mode)) * np.linalg.norm(a, 2) ** 3
    p = analytic.envelope_variance(g.a)
    k3 = (2 * math.pi * g.frequency + 3 / math.sqrt(p)) ** 3
    tol = scale * k3 * h * h / 6 + 8 * math.sqrt(g.variance(mode)) * 4e-6 / h
    for k in range(grad.shape[1]):
        e = frames[k] if mode == "surface" else np.eye(dim_of(mode))[k]
        plus = evaluate(m, pts + h * e, nrm, None, mode, "value").astype(np.float64)
        minus = evaluate(m, pts - h * e, nrm, None, mode, "value").astype(np.float64)
        err = np.abs((plus - minus) / (2 * h) - grad[:, k])
        assert np.all(err <= tol), (k, err.max(), tol)
    # the definition: A^T g, or the object frame's part of A^T g3
    mapped, mapped_n, _ = m.to_noise_space(pts, nrm)
    base = evaluate(g, mapped, mapped_n, None, mode, "gradient").astype(np.float64)
    if mode == "surface":
        s1, s2 = analytic.tangent_frames(mapped_n)
        v = (base[:, :1] * s1 + base[:, 1:] * s2) @ a
        want = np.stack([np.sum(v * frames[0], 1), np.sum(v * frames[1], 1)], 1)
    else:
        want = base @ a
    np.testing.assert_allclose(grad, want, rtol=1e-5, atol=1e-4)


def test_mapped_gradient_variance_follows_the_map():
    g = GaborNoise(frequency=2.0, spectrum="anisotropic", direction=(0.3, 0.5, 0.81), seed=2)
    m = MappedNoise(g, A3, T3)
    cov = g.gradient_covariance("solid")
    assert m.gradient_variance("solid") == pytest.approx(np.trace(A3.T @ cov @ A3))
    rng = np.random.default_rng(10)
    n = 6000
    pts, nrm = grid_points("surface", 2.2 * g.radius * 2, n, rng)
    pts = pts @ np.linalg.inv(A3).T  # spread in noise space as the grid is
    grad = evaluate(m, pts, nrm, None, "surface", "gradient").astype(np.float64)
    g2 = np.sum(grad * grad, 1)
    want = m.gradient_variance("surface", truncated=True)
    assert abs(g2.mean() - want) < 5 * g2.std() / math.sqrt(n), (g2.mean(), want)


@pytest.mark.parametrize("mode", MODES)
def test_streamed_lanes_give_the_resident_outputs(mode):
    """evaluate's CUDA path (staging lanes, chunks, the complex outputs' scratch) run on
    the CPU gives the resident path's numbers for every output."""
    from warp_kernels.args import check_inputs

    g = GaborNoise(frequency=2.0, seed=8)
    rng = np.random.default_rng(11)
    pts, nrm, fp = sample(mode, 3000, rng, footprint=0.05)
    pts32, nrm32, _, fp32 = check_inputs(pts, nrm, fp, mode, np.float32, values=False)
    host = [np.ascontiguousarray(pts32), nrm32 if mode == "surface" else None, fp32]
    for output in OUTPUTS:
        want = evaluate(g, pts, nrm, fp, mode, output)
        got = g._evaluate_streamed(host, mode, "cpu", chunk=701, output=output)
        np.testing.assert_array_equal(got, want, err_msg=output)


@pytest.mark.parametrize("mode", MODES)
def test_evaluate_complex_is_value_and_quadrature(mode):
    g = GaborNoise(frequency=2.0, seed=13)
    rng = np.random.default_rng(14)
    pts, nrm, fp = sample(mode, 2000, rng, footprint=0.05)
    for footprint in (None, fp):
        z = g.evaluate_complex(pts, nrm, footprint, mode=mode, device="cpu")
        assert z.shape == (2000, 2) and z.dtype == np.float32
        # Re z is the value kernel's number: the same cosine, the same sum
        np.testing.assert_array_equal(z[:, 0], evaluate(g, pts, nrm, footprint, mode, "value"))
        np.testing.assert_array_equal(z[:, 1], evaluate(g, pts, nrm, footprint, mode, "quadrature"))
    assert g.evaluate_complex(pts[:0], None if nrm is None else nrm[:0], mode=mode).shape == (0, 2)

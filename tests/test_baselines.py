"""Perlin and wavelet noise, frequency clamping (supplement Sec. 1), fractal sums, aliasing."""

import importlib.util
import pathlib
import sys

import numpy as np
import pytest

from warp_kernels import Fractal, GaborNoise, PerlinNoise, WaveletNoise, clamping, wavelet

ROOT = pathlib.Path(__file__).resolve().parents[1]


def footprint_for(f_c: np.ndarray, frequency: float, dim: int = 3) -> np.ndarray:
    """Footprints (N, dim, 2) whose Sec. 1 Nyquist frequency is f_c: the larger column has
    norm 1 / (4 f_c frequency), the other is shorter and points elsewhere."""
    big = 1.0 / (4.0 * np.asarray(f_c) * frequency)
    fp = np.zeros((len(big), dim, 2))
    fp[:, 0, 0] = big * 0.6
    fp[:, 1, 0] = big * 0.8
    fp[:, 1, 1] = big * 0.3
    return fp


# ---------------------------------------------------------------------------------------
# clamping weights


def test_clamp_weight_cases():
    f_min, f_max = 0.25, 0.95
    w = clamping.clamp_weights([0.0, 0.1, 0.2499, 0.95, 1.0, 5.0, np.inf], f_min, f_max)
    np.testing.assert_array_equal(w, [0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0])
    f_c = np.linspace(f_min, f_max, 11)
    t = (f_c - f_min) / (f_max - f_min)
    np.testing.assert_allclose(clamping.clamp_weights(f_c, f_min, f_max), 3 * t**2 - 2 * t**3)
    # continuous at both ends, monotone in between
    assert clamping.clamp_weights([f_min + 1e-9], f_min, f_max)[0] < 1e-12
    assert clamping.clamp_weights([f_max - 1e-9], f_min, f_max)[0] > 1.0 - 1e-12
    assert np.all(np.diff(clamping.clamp_weights(f_c, f_min, f_max)) > 0)


def test_nyquist_is_eqn_1_with_the_larger_column():
    fp = np.zeros((2, 3, 2))
    fp[0, :, 0] = [0.03, 0.0, 0.04]  # |J_0| = 0.05
    fp[0, :, 1] = [0.0, 0.01, 0.0]
    fp[1, :, 1] = [0.0, 0.2, 0.0]  # the second column is the larger one
    f_c = clamping.nyquist_frequency(fp, frequency=5.0)
    # Delta = 2 * max|J_i| * frequency, f_c = 1 / (2 Delta)
    np.testing.assert_allclose(f_c, [1.0 / (2 * 2 * 0.05 * 5.0), 1.0 / (2 * 2 * 0.2 * 5.0)])
    assert np.isinf(clamping.nyquist_frequency(np.zeros((1, 3, 2)), 5.0)[0])


@pytest.mark.parametrize("cls,band", [(PerlinNoise, (0.25, 0.95)), (WaveletNoise, (0.25, 0.5))])
@pytest.mark.parametrize("mode", ["solid", "planar"])
def test_kernel_clamps_with_sec1_weight(cls, band, mode):
    kwargs = {"tile_size": 16} if cls is WaveletNoise else {}
    noise = cls(frequency=3.0, seed=5, **kwargs)
    assert (noise.f_min, noise.f_max) == band
    dim = 2 if mode == "planar" else 3
    f_c = np.array([0.05, band[0] - 1e-3, band[0] + 0.02, np.mean(band), band[1] - 0.02, 2.0])
    f_c = np.repeat(f_c, 40)
    rng = np.random.default_rng(3)
    pts = rng.uniform(-4.0, 4.0, (len(f_c), dim))
    plain = noise.evaluate(pts, mode=mode, device="cpu")
    clamped = noise.evaluate(pts, footprint=footprint_for(f_c, 3.0, dim), mode=mode, device="cpu")
    want = clamping.clamp_weights(f_c, *band) * plain
    np.testing.assert_allclose(clamped, want, atol=2e-6)
    assert np.all(clamped[:80] == 0.0)  # f_c < f_min: w = 0
    np.testing.assert_array_equal(clamped[-40:], plain[-40:])  # f_c >= f_max: w = 1


@pytest.mark.parametrize("cls", [PerlinNoise, WaveletNoise])
def test_octaves_clamped_each_with_its_own_weight(cls):
    kwargs = {"tile_size": 16} if cls is WaveletNoise else {}
    f, lac, gain = 2.0, 2.0, 0.5
    rng = np.random.default_rng(8)
    pts = rng.uniform(-5.0, 5.0, (300, 3))
    one = cls(frequency=f, seed=2, octaves=1, **kwargs).evaluate(pts, device="cpu")
    two = cls(frequency=f, seed=2, octaves=2, **kwargs).evaluate(pts, device="cpu")
    three = cls(frequency=f, seed=2, octaves=3, lacunarity=lac, gain=gain, **kwargs)
    lo, hi = three.f_min, three.f_max
    # octave 0 sees f_c >= f_max (w = 1), octave 1 f_c / 2 inside the band, octave 2 below
    f_c = np.full(len(pts), 0.97)
    assert f_c[0] >= hi and lo < f_c[0] / 2 < hi and f_c[0] / 4 < lo
    w = clamping.octave_weights(footprint_for(f_c, f), f, 3, lac, lo, hi)
    assert np.all(w[:, 0] == 1.0) and np.all(w[:, 2] == 0.0) and 0.0 < w[0, 1] < 1.0
    got = three.evaluate(pts, footprint=footprint_for(f_c, f), device="cpu")
    # octave 1's own contribution is gain * n_1 = two - one
    np.testing.assert_allclose(got, one + w[:, 1] * (two - one), atol=2e-6)


def test_huge_and_zero_footprints():
    noise = PerlinNoise(frequency=4.0, seed=1, octaves=3)
    pts = np.random.default_rng(0).uniform(-2, 2, (200, 3))
    plain = noise.evaluate(pts, device="cpu")
    np.testing.assert_array_equal(
        noise.evaluate(pts, footprint=np.zeros((200, 3, 2)), device="cpu"), plain
    )
    huge = np.zeros((200, 3, 2))
    huge[:, 0, 0] = 10.0
    assert np.all(noise.evaluate(pts, footprint=huge, device="cpu") == 0.0)


# ---------------------------------------------------------------------------------------
# wavelet tile and kernels


def test_wavelet_tile_is_zero_mean_and_band_limited():
    n = 32
    tile = wavelet.build_tile(n, seed=4)
    assert abs(tile.mean()) < 1e-10 * tile.std()
    power = np.abs(np.fft.fftn(tile)) ** 2
    f = np.abs(np.fft.fftfreq(n))
    low = (f[:, None, None] < 0.25) & (f[None, :, None] < 0.25) & (f[None, None, :] < 0.25)
    # white noise would put low.mean() (about 10 %) of its energy below half-Nyquist
    assert low.mean() > 0.09
    assert power[low].sum() / power.sum() < 0.015
    # and the coarse part that was removed is not trivial: R had unit variance per cell
    assert 0.5 < tile.var() < 4.0


def test_wavelet_projection_is_an_l2_projection():
    p = wavelet.coarse_projection(16)
    np.testing.assert_allclose(p @ p, p, atol=1e-12)  # idempotent
    np.testing.assert_allclose(p @ np.ones(16), np.ones(16), atol=1e-12)  # keeps constants
    g = wavelet.gram_matrix(16)
    np.testing.assert_allclose(g @ p, (g @ p).T, atol=1e-12)  # orthogonal in the G metric


@pytest.mark.parametrize("mode", ["solid", "planar", "surface"])
def test_wavelet_kernel_matches_numpy_reference(mode):
    noise = WaveletNoise(frequency=1.7, seed=9, tile_size=16)
    dim = 2 if mode == "planar" else 3
    rng = np.random.default_rng(1)
    pts = rng.uniform(-30.0, 30.0, (400, dim))
    nrm = rng.standard_normal((400, 3)) if mode == "surface" else None
    got = noise.evaluate(pts, normals=nrm, mode=mode, device="cpu")
    unit = None if nrm is None else nrm / np.linalg.norm(nrm, axis=1)[:, None]
    tile = noise.tile2 if mode == "planar" else noise.tile
    want = wavelet.reference_evaluate(tile, pts * 1.7, unit)
    np.testing.assert_allclose(got, want, atol=1e-4)


@pytest.mark.parametrize("mode", ["solid", "planar"])
def test_wavelet_variance_is_the_tile_variance(mode):
    noise = WaveletNoise(frequency=1.0, seed=3, tile_size=16)
    dim = 2 if mode == "planar" else 3
    pts = np.random.default_rng(2).uniform(0.0, 16.0, (60_000, dim))
    v = noise.evaluate(pts, mode=mode, device="cpu").astype(np.float64)
    assert abs(v.mean()) < 0.02 * np.sqrt(noise.variance(mode))
    assert v.var() == pytest.approx(noise.variance(mode), rel=0.03)


def test_projected_wavelet_keeps_the_band_limit_on_a_plane():
    # Cook & DeRose's point: slicing solid noise folds low frequencies into the surface,
    # projecting along the normal does not (projection-slice theorem)
    noise = WaveletNoise(frequency=1.0, seed=6, tile_size=32)
    m = 64
    u, v = np.meshgrid(np.arange(m) * 0.5, np.arange(m) * 0.5, indexing="ij")
    normal = np.array([0.3, 0.5, 0.81])
    normal /= np.linalg.norm(normal)
    t1 = np.cross(normal, [1.0, 0.0, 0.0])
    t1 /= np.linalg.norm(t1)
    t2 = np.cross(normal, t1)
    pts = u.reshape(-1, 1) * t1 + v.reshape(-1, 1) * t2 + 0.37
    normals = np.broadcast_to(normal, pts.shape)

    def low_fraction(values):
        power = np.abs(np.fft.fft2(values.reshape(m, m) - values.mean())) ** 2
        f = np.fft.fftfreq(m, d=0.5)
        radius = np.hypot(f[:, None], f[None, :])
        return power[radius < 0.125].sum() / power.sum()

    sliced = low_fraction(noise.evaluate(pts, mode="solid", device="cpu"))
    projected = low_fraction(noise.evaluate(pts, normals=normals, mode="surface", device="cpu"))
    assert projected < 0.5 * sliced


# ---------------------------------------------------------------------------------------
# Perlin


def test_perlin_scaling_seeds_and_mean():
    rng = np.random.default_rng(5)
    pts = rng.uniform(-20.0, 20.0, (50_000, 3))
    a = PerlinNoise(frequency=2.5, seed=11)
    v = a.evaluate(pts, device="cpu")
    # frequency scales the lattice: n_f(x) = n_1(f x)
    unit = PerlinNoise(frequency=1.0, seed=11).evaluate(pts * 2.5, device="cpu")
    np.testing.assert_allclose(v, unit, atol=1e-5)
    other = PerlinNoise(frequency=2.5, seed=12).evaluate(pts, device="cpu")
    assert abs(np.corrcoef(v, other)[0, 1]) < 0.03
    assert abs(v.mean()) < 0.02 * np.sqrt(a.variance())


def test_perlin_is_zero_at_its_lattice_points():
    """Gradient noise is a sum of g . (x - corner) ramps faded by corner distance: at a
    lattice point every term vanishes, in every octave (lacunarity 2 keeps lattice points
    on the finer lattices), planar and solid; between them it is not zero."""
    k = np.random.default_rng(1).integers(-50, 50, (2000, 3)).astype(np.float64)
    for octaves in (1, 3):
        noise = PerlinNoise(frequency=2.5, seed=11, octaves=octaves, lacunarity=2.0)
        np.testing.assert_array_equal(noise.evaluate(k / 2.5, device="cpu"), 0.0)
        planar = noise.evaluate(k[:, :2] / 2.5, mode="planar", device="cpu")
        np.testing.assert_array_equal(planar, 0.0)
        between = noise.evaluate((k + 0.3) / 2.5, device="cpu")
        assert np.abs(between).min() > 0.0 and between.std() > 0.1


# ---------------------------------------------------------------------------------------
# octave sums


def variance_and_error(x: np.ndarray) -> tuple[float, float]:
    """Sample variance and its standard error sqrt((m4 - s^4) / N), from the samples."""
    d = x - x.mean()
    var = float(np.mean(d * d))
    return var, float(np.sqrt((np.mean(d**4) - var * var) / len(x)))


@pytest.mark.parametrize("cls", [PerlinNoise, WaveletNoise])
def test_octave_sum_variance(cls):
    """Octave k alone (the sum of k + 1 octaves minus the sum of k), divided by gain^k, is a
    one-octave field at lacunarity^k times the frequency: measured at many points its
    variance is octave 0's (the statistics do not depend on scale), the octaves are
    uncorrelated, and the sum's variance is then sum_k gain^(2k) Var_0, which `variance()`
    must report. Tolerances: 5 standard errors, each estimated from the samples (points
    over 64 lattice cells per axis, so samples of one field are nearly independent; the
    correlations' standard error is 1 / sqrt(N))."""
    kwargs = {"tile_size": 32} if cls is WaveletNoise else {}
    gain = 0.6
    pts = np.random.default_rng(7).uniform(0.0, 64.0, (80_000, 3))

    def octave_values(points: np.ndarray):
        sums = [
            cls(frequency=1.0, seed=4, octaves=k, gain=gain, **kwargs).evaluate(
                points, device="cpu"
            )
            for k in range(1, 5)
        ]
        sums = [s.astype(np.float64) for s in sums]
        return [sums[0]] + [(sums[k] - sums[k - 1]) / gain**k for k in range(1, 4)], sums

    octaves, sums = octave_values(pts)
    # octave k is octave 0 shrunk by lacunarity^k: its correlation across a step of
    # 0.3 / 2^k equals octave 0's across 0.3 (standard error of each at most 1 / sqrt(N))
    step = np.array([0.3, 0.0, 0.0])
    rho0 = np.corrcoef(octaves[0], octave_values(pts + step)[0][0])[0, 1]
    assert 0.2 < rho0 < 0.9
    for k in range(1, 4):
        rho = np.corrcoef(octaves[k], octave_values(pts + step / 2**k)[0][k])[0, 1]
        assert abs(rho - rho0) < 5.0 * np.sqrt(2.0 / len(pts))
    var0, se0 = variance_and_error(octaves[0])
    for octave in octaves[1:]:
        var_k, se_k = variance_and_error(octave)
        assert abs(var_k - var0) < 5.0 * np.hypot(se0, se_k)
    for i in range(4):
        for j in range(i + 1, 4):
            assert abs(np.corrcoef(octaves[i], octaves[j])[0, 1]) < 5.0 / np.sqrt(len(pts))
    var, se = variance_and_error(sums[-1])
    assert abs(var - sum(gain ** (2 * k) for k in range(4)) * var0) < 5.0 * np.hypot(se, se0)
    many = cls(frequency=1.0, seed=4, octaves=4, gain=gain, **kwargs)
    # Perlin's variance() is itself measured (2^16 points): its error is about ours
    assert abs(many.variance() - var) < 5.0 * np.sqrt(2.0) * se


def test_gabor_fractal_variance_and_shared_footprint():
    base = GaborNoise(frequency=2.0, bandwidth=1.0, impulses=8.0, seed=3)
    frac = Fractal(base, octaves=3, lacunarity=2.0, gain=0.5)
    assert [layer.frequency for layer in frac.layers] == [2.0, 4.0, 8.0]
    assert len({layer.seed for layer in frac.layers}) == 3
    want = sum(0.25**k * layer.variance(truncated=True) for k, layer in enumerate(frac.layers))
    assert frac.variance(truncated=True) == pytest.approx(want)
    rng = np.random.default_rng(9)
    pts = rng.uniform(-20.0, 20.0, (40_000, 3))
    v = frac.evaluate(pts, device="cpu").astype(np.float64)
    assert v.var() == pytest.approx(want, rel=0.05)
    # every octave is filtered with the same footprint, which keeps half of octave 0 and
    # removes nearly all of octave 2
    fp = np.zeros((len(pts), 3, 2))
    fp[:, 0, 0] = fp[:, 2, 1] = 0.08
    vf = frac.evaluate(pts, footprint=fp, device="cpu").astype(np.float64)
    ratios = [layer.filtered_variance_ratio(fp[0]) for layer in frac.layers]
    assert ratios[0] > 0.4 and ratios[2] < 0.05
    want_f = sum(
        0.25**k * r * layer.variance(truncated=True)
        for k, (r, layer) in enumerate(zip(ratios, frac.layers, strict=True))
    )
    assert vf.var() == pytest.approx(want_f, rel=0.08)


def test_fractal_wraps_baselines_and_factories():
    pts = np.random.default_rng(4).uniform(0.0, 40.0, (60_000, 3))
    frac = Fractal(WaveletNoise(frequency=1.0, seed=2, tile_size=16), octaves=3, gain=0.7)
    assert [layer.frequency for layer in frac.layers] == [1.0, 2.0, 4.0]
    v = frac.evaluate(pts, device="cpu").astype(np.float64)
    assert v.var() == pytest.approx(frac.variance(), rel=0.05)
    # a factory gets each octave's frequency and seed; a footprint clamps each octave
    made = []

    def factory(frequency, seed):
        made.append((frequency, seed))
        return PerlinNoise(frequency=frequency, seed=seed)

    perlin = Fractal(factory, octaves=2, lacunarity=3.0, frequency=1.5, seed=10)
    assert made == [(1.5, 10), (4.5, 11)]
    f_c = np.full(len(pts), 0.95)  # octave 0 unclamped, octave 1 sees 0.95 / 3
    fp = footprint_for(f_c, 1.5)
    got = perlin.evaluate(pts, footprint=fp, device="cpu")
    w1 = clamping.clamp_weights([0.95 / 3.0], 0.25, 0.95)[0]
    want = PerlinNoise(frequency=1.5, seed=10).evaluate(pts, device="cpu")
    want = want + 0.5 * w1 * PerlinNoise(frequency=4.5, seed=11).evaluate(pts, device="cpu")
    np.testing.assert_allclose(got, want, atol=2e-6)


# ---------------------------------------------------------------------------------------
# argument checks


@pytest.mark.parametrize(
    "make,field",
    [
        (lambda: PerlinNoise(frequency=-1.0), "frequency"),
        (lambda: PerlinNoise(octaves=0), "octaves"),
        (lambda: PerlinNoise(lacunarity=1.0), "lacunarity"),
        (lambda: PerlinNoise(gain=1.5), "gain"),
        (lambda: PerlinNoise(f_min=0.6, f_max=0.5), "f_max"),
        (lambda: PerlinNoise(seed=1.5), "seed"),
        (lambda: WaveletNoise(tile_size=7), "tile_size"),
        (lambda: WaveletNoise(f_min=float("nan")), "f_min"),
        (lambda: Fractal(object()), "base"),
        (lambda: Fractal(GaborNoise(), octaves=40), "octaves"),
    ],
)
def test_bad_constructor_arguments(make, field):
    with pytest.raises(ValueError, match=f"^{field}:"):
        make()


@pytest.mark.parametrize("cls", [PerlinNoise, WaveletNoise])
def test_bad_evaluate_arguments(cls):
    noise = cls(**({"tile_size": 8} if cls is WaveletNoise else {}))
    pts = np.zeros((4, 3))
    with pytest.raises(ValueError, match="^mode:"):
        noise.evaluate(pts, mode="volume")
    with pytest.raises(ValueError, match="^normals:"):
        noise.evaluate(pts, mode="surface")
    with pytest.raises(ValueError, match="^footprint:"):
        noise.evaluate(pts, footprint=np.zeros((4, 2, 2)))
    with pytest.raises(ValueError, match="^points:"):
        noise.evaluate(np.full((4, 3), np.nan))


# ---------------------------------------------------------------------------------------
# the aliasing measurement


def _aliasing_module():
    spec = importlib.util.spec_from_file_location("aliasing", ROOT / "benchmarks" / "aliasing.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules["aliasing"] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def test_ray_plane_footprint_matches_finite_differences():
    al = _aliasing_module()
    cam = al.Camera(width=32, height_px=16)
    px, py = np.array([3.5, 20.5]), np.array([2.5, 13.5])
    _, dpdx, dpdy = cam.hits(px, py)
    h = 1e-4
    fx = (cam.hits(px + h, py)[0] - cam.hits(px - h, py)[0]) / (2 * h)
    fy = (cam.hits(px, py + h)[0] - cam.hits(px, py - h)[0]) / (2 * h)
    np.testing.assert_allclose(dpdx, fx, rtol=1e-5)
    np.testing.assert_allclose(dpdy, fy, rtol=1e-5)


def test_filtered_gabor_aliases_less_than_unfiltered():
    al = _aliasing_module()
    cam = al.Camera(width=64, height_px=36)
    noises = al.make_noises(4.0, octaves=1, seed=0, tile_size=16)
    rows, images = al.measure(cam, noises, spp=16)
    stat = {(r["noise"], r["method"], r["band"]): r for r in rows}
    unf, filt = stat["gabor", "unfiltered", "far"], stat["gabor", "filtered", "far"]
    assert filt["rmse"] < 0.5 * unf["rmse"]
    assert unf["var"] > 2.0  # aliasing: energy the filtered reference does not have
    assert 0.7 < filt["var"] < 1.3  # filtering keeps the reference's detail
    # clamping removes the far band's aliasing and its detail along with it
    for name in ("perlin", "wavelet"):
        assert stat[name, "filtered", "far"]["var"] < 0.6
        assert stat[name, "filtered", "far"]["rmse"] < stat[name, "unfiltered", "far"]["rmse"]
    assert images["gabor"][0].shape == (36, 64)

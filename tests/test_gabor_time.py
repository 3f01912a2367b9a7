"""Noise in time (`warp_kernels.animation`): the still noise at t = 0 bit for bit, exact
loops, every frame's statistics as today's, the temporal autocorrelation against its closed
form, and the shutter's analytic blur against Monte-Carlo averages over the shutter."""

import math

import numpy as np
import pytest
import warp as wp
from test_gabor_stats import periodogram, radial_profile

from warp_kernels import Fractal, GaborNoise, MappedNoise, PerlinNoise, WaveletNoise, animation
from warp_kernels.args import ArgumentError, check_inputs
from warp_kernels.noise import AtTime, EvalContext

DEV = "cpu"
A3 = np.array([[1.1, 0.2, 0.0], [0.0, 0.9, 0.1], [0.1, 0.0, 1.3]])


def inputs(mode, n=800, seed=0, spread=3.0, sigma=0.05):
    rng = np.random.default_rng(seed)
    dim = 2 if mode == "planar" else 3
    p = rng.uniform(-spread, spread, (n, dim)).astype(np.float32)
    nrm = rng.standard_normal((n, 3)).astype(np.float32) if mode == "surface" else None
    fp = rng.normal(0, sigma, (n, dim, 2)).astype(np.float32)
    return p, nrm, fp


def animated(**kw):
    args = dict(frequency=3.0, impulses=12.0, seed=5, speed=2.5, drift=(0.4, -0.2, 0.1))
    args.update(kw)
    return GaborNoise(**args)


def still(**kw):
    args = dict(frequency=3.0, impulses=12.0, seed=5)
    args.update(kw)
    return GaborNoise(**args)


@pytest.mark.parametrize("mode", ["planar", "solid", "surface"])
@pytest.mark.parametrize("output", ["value", "phase", "intensity", "gradient"])
@pytest.mark.parametrize("filtered", [False, True])
def test_time_zero_is_todays_noise_bit_for_bit(mode, output, filtered):
    p, nrm, fp = inputs(mode)
    fp = fp if filtered else None
    want = still().evaluate(p, nrm, fp, mode, DEV, output=output)
    got = animated().evaluate(p, nrm, fp, mode, DEV, output=output, time=0.0, loop=3.0)
    assert np.array_equal(got, want)
    # a still noise at any time: only the drift moves it (speed 0, drift 0: nothing)
    idle = still().evaluate(p, nrm, fp, mode, DEV, output=output, time=0.73)
    assert np.array_equal(idle, want)


def test_time_zero_octaves_and_mappings_are_todays_noise():
    p, _, fp = inputs("solid")
    for make in (
        lambda g: Fractal(g, octaves=3, gain=0.6),
        lambda g: MappedNoise(g, A3, [0.3, -1.0, 2.0]),
    ):
        want = make(still()).evaluate(p, footprint=fp, device=DEV)
        got = make(animated()).evaluate(p, footprint=fp, device=DEV, time=0.0)
        assert np.array_equal(got, want)


def test_turn_rates_follow_their_law():
    cells = np.stack(np.meshgrid(*[np.arange(-6, 6)] * 3, indexing="ij"), -1).reshape(-1, 3)
    for speed in (0.4, 1.0, 3.5):
        noise = still(speed=speed)
        *_, k = noise.impulses_in_cells(cells, turns=True, capacity=256)
        assert np.all(k == np.rint(k))
        n = len(k)
        # E|k| = speed, and k is symmetric
        se = float(np.std(np.abs(k))) / math.sqrt(n) + 1e-9
        assert abs(float(np.mean(np.abs(k))) - speed) < 4 * se + 1e-12
        assert abs(float(np.mean(np.sign(k)[k != 0]))) < 4 / math.sqrt(max(1, (k != 0).sum()))
        # the histogram of |k| against the law
        top = 12
        counts = np.bincount(np.minimum(np.abs(k).astype(int), top), minlength=top + 1)
        pmf = animation.turn_rate_pmf(speed, top + 1)
        pmf[top] = 1.0 - pmf[:top].sum()
        ok = pmf * n > 20
        chi2 = float(np.sum((counts[ok] - n * pmf[ok]) ** 2 / (n * pmf[ok])))
        print(f"speed {speed}: {n} impulses, mean |k| {np.mean(np.abs(k)):.4f}, chi2 {chi2:.1f}")
        assert chi2 < 3.0 * ok.sum() + 10.0
        assert counts[~ok].sum() <= 20 * max(1, (~ok).sum()) + 0.01 * n
    # the kernels' draw and its float64 twin agree on the law's inverse
    u = np.array([0.0, 0.3, 0.75, 0.999])
    assert list(animation.turn_rates_from_uniform(u, [0.7, 0.2, 0.9, 0.9], 1.0)) == [
        1.0,
        -1.0,
        1.0,
        1.0,
    ]


@pytest.mark.parametrize("mode", ["planar", "solid", "surface"])
@pytest.mark.parametrize("output", ["value", "quadrature", "gradient"])
def test_the_noise_loops_exactly(mode, output):
    p, nrm, fp = inputs(mode)
    noise = animated(drift=None, speed=3.0)
    loop = 2.5
    for t in (0.31, 1.7):
        a = noise.evaluate(p, nrm, fp, mode, DEV, output=output, time=t, loop=loop, shutter=0.2)
        b = noise.evaluate(
            p, nrm, fp, mode, DEV, output=output, time=t + loop, loop=loop, shutter=0.2
        )
        c = noise.evaluate(
            p, nrm, fp, mode, DEV, output=output, time=t - 3 * loop, loop=loop, shutter=0.2
        )
        scale = float(np.abs(a).max())
        print(f"{mode} {output} t {t}: |n(t + T) - n(t)| <= {np.abs(b - a).max():.3g}")
        assert np.allclose(b, a, rtol=0, atol=8e-7 * scale)
        assert np.allclose(c, a, rtol=0, atol=8e-7 * scale)
    # whole turns: the frames run continuously through the wrap, t -> T meets t = 0
    near = noise.evaluate(
        p, nrm, fp, mode, DEV, output=output, time=loop * (1 - 1e-5), loop=loop, shutter=0.2
    )
    start = noise.evaluate(p, nrm, fp, mode, DEV, output=output, time=0.0, loop=loop, shutter=0.2)
    assert np.abs(near - start).max() < 1e-2 * scale
    # and the frames differ from the still noise between
    s = noise.evaluate(p, nrm, fp, mode, DEV, output=output)
    assert np.abs(a - s).max() > 0.1 * scale


def test_a_drift_over_whole_periods_loops():
    period = 2.0
    noise = animated(period=period, drift=(2 * period, -period, 0.0), speed=1.5)
    p, _, fp = inputs("solid")
    loop = 1.0
    a = noise.evaluate(p, footprint=fp, device=DEV, time=0.4, loop=loop)
    b = noise.evaluate(p, footprint=fp, device=DEV, time=0.4 + loop, loop=loop)
    assert np.allclose(b, a, rtol=0, atol=2e-6 * float(np.abs(a).max()))
    # the drift is the pattern advected: a speed-0 noise at t is the still one at x - v t
    moving = still(period=period, drift=(0.3, 0.1, -0.2))
    t = 0.77
    shifted = p.astype(np.float64) - t * np.array([0.3, 0.1, -0.2])
    want = still(period=period).evaluate(shifted, device=DEV)
    got = moving.evaluate(p, device=DEV, time=t)
    assert np.allclose(got, want, atol=3e-5 * float(np.abs(want).max()))


def test_octave_sums_and_mappings_loop():
    p, _, fp = inputs("solid")
    for noise in (
        Fractal(animated(drift=None), octaves=3, gain=0.6),
        MappedNoise(animated(drift=None), A3, [0.3, -1.0, 2.0]),
    ):
        for output in ("value", "phase", "gradient"):
            a = noise.evaluate(p, footprint=fp, device=DEV, output=output, time=0.2, loop=0.5)
            b = noise.evaluate(p, footprint=fp, device=DEV, output=output, time=0.7, loop=0.5)
            ok = np.isclose(b, a, rtol=0, atol=1e-5 * float(np.abs(a).max()))
            if output == "phase":  # the branch cut: -pi and pi are one phase
                ok |= np.isclose(np.abs(b - a), 2 * np.pi, atol=1e-4)
            assert ok.all()


def test_launch_takes_the_clock_as_evaluate_does():
    p, _, fp = inputs("solid")
    noise = Fractal(animated(), octaves=2)
    clock = animation.check_clock(0.45, 2.0, 0.3)
    want = noise.evaluate(p, footprint=fp, device=DEV, time=0.45, loop=2.0, shutter=0.3)

    def put(a):
        return wp.array(np.ascontiguousarray(a), dtype=wp.vec3, device=DEV)

    ctx = EvalContext(put(p), None, put(fp[:, :, 0]), put(fp[:, :, 1]), device=DEV, clock=clock)
    got = noise.launch(ctx).numpy()
    assert np.allclose(got, want, rtol=0, atol=1e-6 * float(np.abs(want).max()))
    fixed = AtTime(noise, clock)
    assert np.array_equal(fixed.evaluate(p, footprint=fp, device=DEV), want)
    assert np.allclose(fixed.launch(ctx.replace(clock=None)).numpy(), got, atol=0)
    with pytest.raises(ArgumentError) as err:
        fixed.evaluate(p, device=DEV, time=1.0)
    assert err.value.field == "time"


@pytest.mark.parametrize("mode", ["planar", "solid"])
def test_every_frame_has_todays_mean_and_variance(mode):
    noise = GaborNoise(frequency=4.0, impulses=16.0, seed=7, speed=2.0, drift=(0.5, 0.2, 0.0))
    dim = 2 if mode == "planar" else 3
    points = np.random.default_rng(11).uniform(-40.0, 40.0, (200_000, dim))
    expected = noise.variance(mode, truncated=True)
    for t in (0.0, 0.37, 0.81):
        v = noise.evaluate(points, mode=mode, device=DEV, time=t, loop=1.0)
        print(f"{mode} t {t}: var / analytic {float(v.var()) / expected:.4f}")
        assert abs(float(v.mean())) < 0.02 * math.sqrt(expected)
        assert float(v.var()) == pytest.approx(expected, rel=0.03)


def test_every_frame_has_todays_power_spectrum():
    side, n = 32.0, 512
    noise = GaborNoise(frequency=4.0, impulses=16.0, seed=3, period=side, speed=3.0)
    edges = np.arange(0.5, 8.01, 0.5)
    freqs = periodogram(noise, side, n)[1]
    analytic_grid = noise.power_spectrum(freqs.reshape(-1, 2)).reshape(n, n)
    want = radial_profile(analytic_grid, freqs, edges)
    strong = want > 0.2 * want.max()

    class Frame:  # the periodogram's evaluate, at one frame
        def __init__(self, t):
            self.t = t

        def evaluate(self, pts, **kw):
            return noise.evaluate(pts, **kw, time=self.t, loop=1.0)

    for t in (0.29, 0.64):
        got = radial_profile(periodogram(Frame(t), side, n)[0], freqs, edges)
        print(f"t {t}: spectrum / analytic on the peak {np.round(got[strong] / want[strong], 3)}")
        assert np.argmax(got) == np.argmax(want)
        assert np.allclose(got[strong], want[strong], rtol=0.12)


@pytest.mark.parametrize("speed", [0.5, 1.0, 3.0])
def test_temporal_autocorrelation_matches_its_closed_form(speed):
    noise = GaborNoise(frequency=4.0, impulses=16.0, seed=13, speed=speed)
    points = np.random.default_rng(3).uniform(-60.0, 60.0, (120_000, 2))
    loop = 2.0
    v0 = noise.evaluate(points, mode="planar", device=DEV, time=0.3, loop=loop).astype(np.float64)
    var = noise.variance("planar", truncated=True)
    for lag in (0.1, 0.25, 0.5, 1.0, 1.6):
        v1 = noise.evaluate(points, mode="planar", device=DEV, time=0.3 + lag, loop=loop)
        rho = float(np.mean(v0 * v1)) / var
        want = float(animation.temporal_correlation(speed, lag, loop))
        print(f"speed {speed} lag {lag}: rho {rho:.4f}, closed form {want:.4f}")
        assert rho == pytest.approx(want, abs=0.03)


def test_temporal_autocorrelation_follows_the_drift():
    # R(d - v Delta) rho(Delta): the correlation is that of the point the flow carried
    v = np.array([0.8, -0.3])
    noise = GaborNoise(frequency=4.0, impulses=16.0, seed=17, speed=1.5, drift=(*v, 0.0))
    points = np.random.default_rng(4).uniform(-60.0, 60.0, (120_000, 2))
    var = noise.variance("planar", truncated=True)
    lag = 0.35
    a = noise.evaluate(points, mode="planar", device=DEV, time=0.0, loop=1.0)
    b = noise.evaluate(points + lag * v, mode="planar", device=DEV, time=lag, loop=1.0)
    rho = float(np.mean(a.astype(np.float64) * b)) / var
    want = float(animation.temporal_correlation(1.5, lag))
    print(f"drift: rho {rho:.4f}, closed form {want:.4f}")
    assert rho == pytest.approx(want, abs=0.03)


def frames_over_the_shutter(noise, p, nrm, fp, mode, output, times, loop):
    """Frames at the given times, float64, stacked along axis 0."""
    return np.stack(
        [
            noise.evaluate(p, nrm, fp, mode, DEV, output=output, time=s, loop=loop).astype(
                np.float64
            )
            for s in times
        ]
    )


@pytest.mark.parametrize(
    "mode,output,filtered",
    [
        ("planar", "value", False),
        ("solid", "value", True),
        ("surface", "quadrature", True),
        ("solid", "gradient", True),
    ],
)
def test_the_shutter_blur_is_the_monte_carlo_average(mode, output, filtered):
    noise = animated(drift=None, speed=2.0)
    groups, size, samples = 40, 12, 48
    p, nrm, fp = inputs(mode, n=groups * size, sigma=0.04)
    fp = fp if filtered else None
    t, loop, shutter = 0.4, 1.0, 0.3
    blurred = noise.evaluate(
        p, nrm, fp, mode, DEV, output=output, time=t, loop=loop, shutter=shutter
    ).astype(np.float64)
    # Monte Carlo: each group of points its own uniform times in the shutter, so that the
    # groups' errors are independent
    rng = np.random.default_rng(1)
    z = []
    for g in range(groups):
        part = slice(g * size, (g + 1) * size)
        times = t + shutter * (rng.uniform(size=samples) - 0.5)
        frames = frames_over_the_shutter(
            noise,
            p[part],
            None if nrm is None else nrm[part],
            None if fp is None else fp[part],
            mode,
            output,
            times,
            loop,
        )
        se = frames.std(0, ddof=1) / math.sqrt(samples)
        z.append((blurred[part] - frames.mean(0)) / np.maximum(se, 1e-12))
    z = np.concatenate(z).ravel()
    print(f"{mode} {output}: mean z^2 {np.mean(z * z):.3f}, max |z| {np.abs(z).max():.2f}")
    # (blurred - MC mean) / SE is t-distributed (47 degrees of freedom): E z^2 = 1.04
    assert 0.7 < float(np.mean(z * z)) < 1.45
    assert float(np.abs(z).max()) < 6.0
    # a dense midpoint rule over the shutter is the blur to its own small error
    times = t + shutter * ((np.arange(400) + 0.5) / 400 - 0.5)
    quad = frames_over_the_shutter(noise, p, nrm, fp, mode, output, times, loop).mean(0)
    scale = float(np.abs(quad).max())
    print(f"{mode} {output}: |blur - midpoint rule| <= {np.abs(blurred - quad).max() / scale:.2e}")
    assert np.allclose(blurred, quad, rtol=0, atol=3e-4 * scale)
    # and the blur is not nothing
    sharp = noise.evaluate(p, nrm, fp, mode, DEV, output=output, time=t, loop=loop)
    assert float(np.abs(sharp - blurred).max()) > 0.1 * scale


@pytest.mark.parametrize("speed", [0.6, 2.0, 5.0])
def test_the_shutter_keeps_its_analytic_variance(speed):
    noise = GaborNoise(frequency=4.0, impulses=16.0, seed=21, speed=speed)
    points = np.random.default_rng(8).uniform(-50.0, 50.0, (150_000, 2))
    var = noise.variance("planar", truncated=True)
    for shutter in (0.1, 0.4, 1.0):
        v = noise.evaluate(points, mode="planar", device=DEV, time=0.2, shutter=shutter)
        got = float(v.var()) / var
        want = animation.blur_variance_ratio(speed, shutter)
        print(f"speed {speed} shutter {shutter}: variance ratio {got:.4f}, analytic {want:.4f}")
        assert got == pytest.approx(want, rel=0.05, abs=0.004)
    # a whole-loop shutter keeps the still impulses alone
    assert animation.blur_variance_ratio(speed, 1.0) == pytest.approx(max(0.0, 1.0 - speed))


def test_the_closed_forms_against_their_series():
    for speed in (0.3, 1.0, 2.0, 7.5):
        pmf = animation.turn_rate_pmf(speed, 4000)
        assert pmf.sum() == pytest.approx(1.0, abs=1e-12)
        assert (pmf * np.arange(4000)).sum() == pytest.approx(speed, rel=1e-9)
        lags = np.linspace(0.0, 1.0, 9)
        series = [(pmf * np.cos(2 * np.pi * np.arange(4000) * lag)).sum() for lag in lags]
        assert np.allclose(animation.temporal_correlation(speed, lags), series, atol=1e-9)


@pytest.mark.parametrize(
    "kwargs,field",
    [
        ({"time": 0.5, "loop": 0.0}, "loop"),
        ({"time": 0.5, "loop": -1.0}, "loop"),
        ({"time": 0.5, "loop": math.inf}, "loop"),
        ({"time": 0.5, "loop": 1.0, "shutter": 1.5}, "shutter"),
        ({"time": 0.5, "shutter": -0.1}, "shutter"),
        ({"shutter": 0.1}, "shutter"),
        ({"time": math.nan}, "time"),
        ({"time": "soon"}, "time"),
    ],
)
def test_bad_clocks_name_their_field(kwargs, field):
    with pytest.raises(ArgumentError) as err:
        animated().evaluate(np.zeros((2, 3)), device=DEV, **kwargs)
    assert err.value.field == field


def test_bad_animation_parameters_name_their_field():
    for kwargs, field in (
        ({"speed": -1.0}, "speed"),
        ({"speed": 100.0}, "speed"),
        ({"drift": (1.0, math.nan, 0.0)}, "drift"),
        ({"drift": (1.0e9, 0.0, 0.0)}, "drift"),
    ):
        with pytest.raises(ArgumentError) as err:
            animated(**kwargs)
        assert err.value.field == field


def test_lattice_noises_refuse_a_time():
    p = np.zeros((4, 3))
    for noise in (
        PerlinNoise(frequency=2.0),
        WaveletNoise(frequency=2.0, tile_size=16),
        Fractal(PerlinNoise(frequency=2.0), octaves=2),
    ):
        assert noise.evaluate(p, device=DEV).shape == (4,)
        with pytest.raises(ArgumentError) as err:
            noise.evaluate(p, device=DEV, time=0.0)
        assert err.value.field == "time"
        ctx = EvalContext(wp.zeros(4, dtype=wp.vec3, device=DEV), device=DEV)
        with pytest.raises(ArgumentError) as err:
            noise.launch(ctx.replace(clock=animation.Clock(0.5)))
        assert err.value.field == "time"


@pytest.mark.parametrize("output", ["value", "phase", "gradient"])
def test_the_chunked_lanes_take_the_clock(output):
    # the path CUDA evaluates through (`_evaluate_streamed`), run on the CPU: the same
    # frame as the resident launch
    noise = animated()
    p, nrm, fp = inputs("surface", n=3001)
    clock = animation.check_clock(0.45, 2.0, 0.3)
    want = noise.evaluate(
        p, nrm, fp, "surface", DEV, output=output, time=0.45, loop=2.0, shutter=0.3
    )
    pts, nrm32, _, fp32 = check_inputs(p, nrm, fp, "surface", np.float32)
    got = noise._evaluate_streamed(
        [pts, nrm32, fp32], "surface", DEV, chunk=701, output=output, clock=clock
    )
    np.testing.assert_array_equal(got, want)

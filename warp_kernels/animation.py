"""Noise in time: random-phase Gabor noise whose impulses' phases turn, looping exactly.

Each impulse's phase turns at an integer number k_i of cycles per loop T, and the pattern
may drift with a velocity v:

    n(x, t) = sum_i g(x - v t - x_i; a, omega_i, phi_i + 2 pi k_i t / T)

with g the phase-augmented kernel (Eqn 5) and the sum over the Poisson impulses (Eqn 10).

Loop. k_i is an integer, so each phase has turned k_i whole cycles at t + T:
n(x, t + T) = n(x - v T, t), which is n(x, t) when v T is a multiple of the noise's
period along every axis (or v = 0). The kernels read t as tau = frac(t / T) (float64 on
the host), so t and t + T give the same numbers up to that rounding.

Every frame is today's noise in law. phi_i is uniform on [0, 2 pi) and independent of k_i,
so phi_i + 2 pi k_i t / T mod 2 pi is uniform too (the supplement's argument for sliced
phases, Sec. 2, [Scheinok 1965]): each frame is random-phase Gabor noise with the variance
of Eqn 11 and the power spectrum of Eqn 12, and a translation by v t changes neither. At
t = 0 it is today's noise bit for bit: k_i is drawn after every number the static noise
draws from the impulse's stream (its phase, |omega|, direction), so none of those moves,
and k_i 0 and the shift v 0 add exact zeros.

How fast it boils is the law of k_i. `speed` is E|k_i|, cycles per loop, and k_i = +-|k_i|
with either sign equally likely:
- speed <= 1: |k_i| = 1 with probability speed, else 0 (the rest stands still);
- speed > 1: |k_i| = 1 + G, G geometric on {0, 1, ...} with mean mu = speed - 1,
  P(G = j) = (1 - q) q^j, q = mu / (1 + mu): every impulse turns, drawn by inversion with
  one logarithm, G = floor(ln(1 - u) / ln q), whatever the speed.

Temporal autocorrelation. Two times Delta = t2 - t1 apart see the same impulses, their
phases delta_i = 2 pi k_i Delta / T apart. Campbell's theorem (as for Eqn 11) and the
average over the uniform phase, E_phi[cos(A + phi) cos(B + phi + delta)] = cos(A - B -
delta) / 2, give with k_i symmetric (E sin delta = 0)

    E[n(x, t1) n(x + d, t2)] = R(d - v Delta) rho(Delta),  rho(Delta) = E[cos(2 pi k Delta / T)]

R the spatial autocorrelation (rho(0) = 1: R(0) = sigma^2). In closed form, theta = 2 pi
Delta / T: rho = 1 - speed + speed cos theta for speed <= 1, and for speed > 1
rho = Re E[exp(i theta |k|)] = Re[e^(i theta) (1 - q) / (1 - q e^(i theta))]
    = (1 - q)(cos theta - q) / (1 - 2 q cos theta + q^2)  (`temporal_correlation`).

Motion blur. A shutter open over [t - s/2, t + s/2] averages each term over it; for a
phase turning at k_i / T that is exact:

    (1/s) int cos(theta_i + 2 pi k_i t' / T) dt' = cos(theta_i + 2 pi k_i t / T) sinc(pi k_i s / T),

sinc(x) = sin(x) / x, and the same factor for the complex kernel exp(i .) (its sine too),
so every output (the phase and intensity read off the blurred z, the gradient of the
blurred value) follows. The factor does not depend on x, and the footprint filter is a
convolution in x: the two commute (both linear, acting on different variables), so a
blurred, filtered frame is one evaluation with one factor per impulse. The variance it
keeps, by Campbell's theorem with the per-impulse weight sinc (the uniform phases keep
cross terms out): sigma_s^2 = sigma^2 E[sinc^2(pi k s / T)] (`blur_variance_ratio`);
with a footprint, times the filter's ratio (k_i is independent of omega_i). A shutter
as long as the loop keeps only the still impulses (sinc(pi k) = 0 for k != 0). The drift's
own smear over the shutter (a box of length |v| s along v) is not part of the average:
the blur is that of the phases, at the frame's displacement v t.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .args import ArgumentError, as_float, check_vec3

# The boiling's range: mean cycles per loop (64 keeps k_i * tau well inside float32).
MAX_SPEED = 64.0
# |time|, loop and |drift| bounds: numbers float64 reduces to a loop's fraction exactly
MAX_TIME = 1.0e9
MAX_DRIFT = 1.0e6


@dataclasses.dataclass(frozen=True)
class Clock:
    """A frame's time t, its loop T and its shutter s (`check_clock` makes one)."""

    time: float = 0.0
    loop: float = 1.0
    shutter: float = 0.0

    @property
    def tau(self) -> float:
        """t / T mod 1: the loop's fraction the phases have turned (float64)."""
        return float((self.time / self.loop) % 1.0)


def check_clock(time=None, loop=1.0, shutter=0.0) -> Clock | None:
    """The clock of an evaluation, or None for the still noise (`time` None).

    time : finite, |time| <= MAX_TIME
    loop : T in (0, MAX_TIME]
    shutter : s in [0, loop]; needs a time
    """
    t_loop = as_float("loop", loop)
    if not (math.isfinite(t_loop) and 0.0 < t_loop <= MAX_TIME):
        raise ArgumentError("loop", f"must be finite and in (0, {MAX_TIME:g}], got {loop!r}")
    s = as_float("shutter", shutter)
    if not (math.isfinite(s) and 0.0 <= s <= t_loop):
        raise ArgumentError("shutter", f"must be in [0, loop] (loop {t_loop:g}), got {shutter!r}")
    if time is None:
        if s > 0.0:
            raise ArgumentError("shutter", "needs a time")
        return None
    t = as_float("time", time)
    if not (math.isfinite(t) and abs(t) <= MAX_TIME):
        raise ArgumentError("time", f"must be finite and within +-{MAX_TIME:g}, got {time!r}")
    return Clock(t, t_loop, s)


def clock_kwargs(clock: Clock | None) -> dict:
    """`evaluate`'s time, loop and shutter arguments for `clock` (none for the still noise)."""
    return {} if clock is None else dataclasses.asdict(clock)


def check_speed(speed) -> float:
    """E|k_i| in [0, MAX_SPEED]."""
    v = as_float("speed", speed)
    if not (math.isfinite(v) and 0.0 <= v <= MAX_SPEED):
        raise ArgumentError("speed", f"must be in [0, {MAX_SPEED:g}], got {speed!r}")
    return v


def check_drift(drift) -> np.ndarray:
    """The pattern's velocity v, 3 finite numbers within +-MAX_DRIFT (planar reads x, y)."""
    if drift is None:
        return np.zeros(3)
    if np.ndim(drift) == 1 and len(drift) == 2:
        drift = [*drift, 0.0]
    v = check_vec3("drift", drift)
    if np.any(np.abs(v) > MAX_DRIFT):
        raise ArgumentError("drift", f"must be within +-{MAX_DRIFT:g}, got {drift!r}")
    return v


def geometric_ratio(speed: float) -> float:
    """q of |k| - 1's geometric law for speed > 1 (0 at speed <= 1)."""
    mu = max(0.0, speed - 1.0)
    return mu / (1.0 + mu)


def turn_rate_pmf(speed: float, count: int) -> np.ndarray:
    """P(|k| = j) for j = 0 .. count - 1 (float64)."""
    j = np.arange(count)
    if speed <= 1.0:
        return np.where(j == 0, 1.0 - speed, np.where(j == 1, speed, 0.0))
    q = geometric_ratio(speed)
    return np.where(j >= 1, (1.0 - q) * q ** np.maximum(j - 1, 0), 0.0)


def turn_rates_from_uniform(u, sign_u, speed: float) -> np.ndarray:
    """k from two uniforms in [0, 1) as the kernels draw it (float64 twin): |k| from u
    (Bernoulli, or 1 + floor(ln(1 - u) / ln q)), the sign negative where sign_u < 1/2."""
    u = np.asarray(u, dtype=np.float64)
    if speed <= 1.0:
        mag = (u < speed).astype(np.float64)
    else:
        mag = 1.0 + np.floor(np.log1p(-u) / math.log(geometric_ratio(speed)))
    return np.where(np.asarray(sign_u) < 0.5, -mag, mag)


def temporal_correlation(speed: float, lag, loop: float = 1.0) -> np.ndarray:
    """rho(Delta) = E[cos(2 pi k Delta / T)] in closed form (module docstring)."""
    theta = 2.0 * math.pi * np.asarray(lag, dtype=np.float64) / loop
    c = np.cos(theta)
    if speed <= 1.0:
        return 1.0 - speed + speed * c
    q = geometric_ratio(speed)
    return (1.0 - q) * (c - q) / (1.0 - 2.0 * q * c + q * q)


def blur_variance_ratio(speed: float, shutter: float, loop: float = 1.0) -> float:
    """E[sinc^2(pi k s / T)]: the variance a shutter s keeps (module docstring), summed
    over |k| until the geometric tail is below 1e-16."""
    q = geometric_ratio(speed)
    count = 2 if speed <= 1.0 else int(math.log(1e-16) / math.log(q) + 2) if q > 0 else 2
    j = np.arange(count, dtype=np.float64)
    x = math.pi * j * shutter / loop
    sinc = np.sinc(x / math.pi)  # numpy's sinc is sin(pi y) / (pi y)
    return float(np.sum(turn_rate_pmf(speed, count) * sinc * sinc))


def shutter_factor(k, shutter: float, loop: float = 1.0) -> np.ndarray:
    """sinc(pi k s / T) per impulse (float64)."""
    return np.sinc(np.asarray(k, dtype=np.float64) * shutter / loop)

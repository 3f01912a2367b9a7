"""Cosine and sine of angles given in turns (2 pi t), as Warp functions.

A noise's phase is naturally a number of turns (omega.x + phi / 2 pi): reducing it to
[-1/2, 1/2] is one rounding, after which a short polynomial gives the cosine (and the sine)
to float32 precision, with no library call and no branch. The Gabor kernels sum one such
term per accepted impulse, so this is the inner loop's only transcendental but exp.
"""

from __future__ import annotations

import warp as wp


@wp.func
def cos_turns(t: float) -> float:
    # cos(2 pi t): t - rint(t) in [-1/2, 1/2], then cos(2 pi a) = -cos(2 pi (1/2 - a)) to
    # [0, 1/4], where a polynomial in a^2 (fitted to it, Chebyshev-weighted) is within
    # 1.4e-7 of it in float32: no library call, no branch
    a = wp.abs(t - wp.rint(t))
    far = a > 0.25
    a = wp.where(far, 0.5 - a, a)
    z = a * a
    c = 1.0 + z * (
        -19.73920855 + z * (64.93934655 + z * (-85.4535682 + z * (60.14395234 - z * 24.98183617)))
    )
    return wp.where(far, -c, c)


@wp.func
def sincos_turns(t: float) -> wp.vec2:
    # (cos, sin)(2 pi t): the cosine exactly as cos_turns computes it (the same
    # reduction and polynomial, so Re z is the value's very number); the sine from
    # sin(2 pi a) = sin(2 pi (1/2 - a)) on the far half and a polynomial a P(a^2) on
    # [0, 1/4] (fitted, Chebyshev-weighted: 4e-9 off, 2e-7 in float32), sign of t - rint(t)
    r = t - wp.rint(t)
    a = wp.abs(r)
    far = a > 0.25
    a = wp.where(far, 0.5 - a, a)
    z = a * a
    c = 1.0 + z * (
        -19.73920855 + z * (64.93934655 + z * (-85.4535682 + z * (60.14395234 - z * 24.98183617)))
    )
    s = a * (
        6.28318519 + z * (-41.34166013 + z * (81.60126763 + z * (-76.55502809 + z * 39.57223222)))
    )
    return wp.vec2(wp.where(far, -c, c), wp.where(r < 0.0, -s, s))

"""The scalar outputs of a complex noise z = (Re z, Im z), as a Warp function.

`noise.phasor_output` is its numpy twin (octave sums finish with that one); the outputs
and their definitions are `noise.OUTPUTS`'s: the value Re z, the quadrature Im z, the
intensity |z|, the phase arg z in (-pi, pi] and the phasor profiles of that phase
(Tricard et al. 2019).
"""

from __future__ import annotations

import warp as wp

from .noise import SCALAR_OUTPUTS

# the scalar outputs by number, as `phasor_scalar` reads them (noise.SCALAR_OUTPUTS)
OUTPUT_VALUE = wp.constant(0)
OUTPUT_QUADRATURE = wp.constant(1)
OUTPUT_PHASE = wp.constant(2)
OUTPUT_INTENSITY = wp.constant(3)
OUTPUT_SINE = wp.constant(4)
OUTPUT_SQUARE = wp.constant(5)
OUTPUT_SAWTOOTH = wp.constant(6)
assert SCALAR_OUTPUTS == ("value", "quadrature", "phase", "intensity", "sine", "square", "sawtooth")


@wp.func
def phasor_scalar(z: wp.vec2, output: int) -> float:
    # a scalar output of the complex noise z = (Re, Im): noise.phasor_output's twin
    re = z[0]
    im = z[1]
    if output == OUTPUT_VALUE:
        return re
    if output == OUTPUT_QUADRATURE:
        return im
    r = wp.sqrt(re * re + im * im)
    if output == OUTPUT_INTENSITY:
        return r
    if output == OUTPUT_SQUARE:
        if im >= 0.0:
            return 1.0
        return -1.0
    if output == OUTPUT_SINE:
        if r == 0.0:
            return 0.0
        return im / r
    phase = float(0.0)
    if r != 0.0:
        phase = wp.atan2(im, re)
    if phase <= -wp.pi:
        phase = wp.pi  # atan2(-0, x < 0) = -pi: the range is (-pi, pi]
    if output == OUTPUT_SAWTOOTH:
        return phase / wp.pi
    return phase

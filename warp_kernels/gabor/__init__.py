"""Filtered random-phase Gabor noise as Warp kernels: planar, solid and surface.

Lagae & Drettakis, "Filtering Solid Gabor Noise" (SIGGRAPH 2011) and its supplement
(report CW605), cited as "Eqn N". The noise is a sum of phase-augmented Gabor kernels
g(x; a, omega, phi) = exp(-pi a^2 |x|^2) cos(2 pi omega.x + phi) (Eqn 5) over a Poisson
process of density lambda with phases uniform in [0, 2 pi) (Eqn 10), evaluated by sparse
convolution: space is cut into cells of size >= the kernel radius r, each cell's impulses
are drawn from a PRNG seeded by a hash of its integer coordinates, and a point sums the
impulses of the cells its (filtered) kernels can reach.

Filtering convolves every kernel with a Gaussian pixel filter N(0, J J^T). The result is
again a Gabor kernel (`analytic.filtered_kernel` derives it):
c exp(-x^T C^-1 x / 2) cos(2 pi omega'.x + phi) with C = p I + J J^T. Every matrix there
is written through the 2x2 G = p I + J^T J (Eqn 16 with Woodbury), so the rank-2 Sigma_f
of a surface footprint in 3D is never inverted.

Outputs (`noise.OUTPUTS`). The noise is Re z of the complex noise
z(x) = sum_i exp(-pi a^2 |x - x_i|^2) exp(i (2 pi omega_i.(x - x_i) + phi_i)). The filter
is a convolution with the real Gaussian N(0, J J^T), linear, so it applies to z term by
term, and a complex kernel filters to c exp(-q / 2) exp(i (2 pi omega'.x + phi)) with the
very c, C and omega' of the real one (the real derivation only uses cos = Re exp(i .)).
So the filtered value and quadrature are Re and Im of one filtered z, and the phase and
intensity, non-linear in z, are read off it: arg(F z) and |F z|, not F arg z (which has
no meaning across the branch cut) nor F |z|. What that does:
- the intensity fades: |F z| <= F |z| (triangle inequality), and its mean square is 2
  sigma^2 times the filtered variance ratio (`filtered_variance_ratio`), so it goes to 0
  with the value where the footprint spans many wavelengths;
- the phase does not fade: the phi_i are uniform and independent, so z exp(i alpha) has
  the law of z and arg(F z) stays uniform on (-pi, pi]; it becomes the phase of a weaker
  sum, whose kernels are damped by c_i = kappa exp(-2 pi^2 omega^T M omega) (most for
  frequencies along the footprint, Eqn 16's M) and whose frequencies move to
  omega_i' = C^-1 P omega_i; where |F z| is small it is ill-conditioned, as the
  unfiltered phase is near the noise's zeros;
- the phasor profiles (Tricard et al. 2019) are functions of that phase: `sine` =
  Im(F z) / |F z| is continuous where F z != 0, `square` and `sawtooth` keep their jumps
  (the filter band-limits z, not a profile of its phase).
The gradient is that of the filtered value, d/dx (F n) = F (d n / dx): the derivative of
each filtered term's closed form (`filtering.gabor_term_gradient`). Each output kind is its own
kernel variant (`kernels.gabor_kernel(mode, kind)`), sharing the value's amplitudes and phases.

The package, in the order a point's value is made:
- `impulses`: the parameters (`GaborParams`) and each cell's impulses: hash, Poisson
  count, positions, frequencies and phases;
- `filtering`: a footprint reduced to the filtered kernels' forms (`GaborFilter`) and the
  support they reach;
- `kernels`: the cell loop, its variants (built on first use, cached) and `load`;
- `gabor_noise`: `GaborNoise`, the host class.
"""

from ..args import MODES
from .gabor_noise import EVAL_CHUNK, GaborNoise
from .impulses import MODE_PLANAR, MODE_SOLID, MODE_SURFACE, GaborParams
from .kernels import (
    MAX_BOX_CELLS,
    gabor_kernel,
    kernel_table,
    kernel_variants,
    load,
    surface_kernel,
    warp_modules,
)

__all__ = [
    "EVAL_CHUNK",
    "MAX_BOX_CELLS",
    "MODES",
    "MODE_PLANAR",
    "MODE_SOLID",
    "MODE_SURFACE",
    "GaborNoise",
    "GaborParams",
    "gabor_kernel",
    "kernel_table",
    "kernel_variants",
    "load",
    "surface_kernel",
    "warp_modules",
]

"""What Perlin and wavelet noise share as `Noise` objects: one output (the value), octave
sums in their own kernels, frequency clamping for a filter (`clamping`), no closed-form
spectrum and no analytic gradient.

A subclass gives its kernel launch on vec3 device arrays (`_launch3`) and says whether it
reads the normals (`reads_normals`: wavelet noise projects along them, Perlin noise is
the solid noise at the surface points); the checked host entry point, the device entry
point and the rest of the interface are written here once.
"""

from __future__ import annotations

import inspect

import numpy as np
import warp as wp

from . import _runtime, clamping, mapping
from .args import (
    FREQUENCY_RANGE,
    ArgumentError,
    check_float,
    check_mode,
    check_octaves,
    check_seed,
)
from .fractal import device_inputs, prepare_inputs
from .noise import EvalContext, NoiseBase, no_gradient, no_spectrum
from .period import check_period, check_whole_lacunarity, lattice_cells, wrap_points

# a periodic lattice's cell counts, times the octaves' lacunarity, stay ints on the device
MAX_PERIOD_CELLS = 1 << 30


class LatticeNoise(NoiseBase):
    """The `Noise` interface of a value-only lattice noise (see the module docstring)."""

    reads_normals = False

    def _check_field(self, frequency, seed) -> None:
        """The lattice's scale and its realisation."""
        self.frequency = check_float("frequency", frequency, *FREQUENCY_RANGE)
        self.seed = check_seed(seed)

    def _check_octaves(self, octaves, lacunarity, gain, f_min, f_max) -> None:
        """The octave sum and the clamping band (`clamping.check_band`)."""
        self.octaves, self.lacunarity, self.gain = check_octaves(octaves, lacunarity, gain)
        self.f_min, self.f_max = clamping.check_band(f_min, f_max)

    def _check_period(self, period) -> None:
        """The period (`period.check_period`), after the frequency and the octaves: a
        periodic lattice holds whole cells (`period.lattice_cells`) in every octave, so the
        lacunarity is a whole number and the finest octave's cell count fits an int."""
        self.period = check_period(period)
        if self.period is None:
            return
        check_whole_lacunarity(self.lacunarity, self.octaves)
        finest = lattice_cells(self.period, self.frequency).max() * round(self.lacunarity) ** (
            self.octaves - 1
        )
        if finest >= MAX_PERIOD_CELLS:
            raise ArgumentError(
                "period",
                f"{finest} lattice cells a period in the finest octave, more than "
                f"{MAX_PERIOD_CELLS - 1}: shorten the period or use fewer octaves",
            )

    def lattice_scales(self, cells: np.ndarray) -> np.ndarray:
        """(3,) lattice cells per unit along each axis: `frequency`, or cells / period along
        a repeating axis (the lattice stretched to hold whole cells)."""
        if self.period is None:
            return np.full(3, self.frequency)
        return np.where(self.period > 0, cells / np.where(self.period > 0, self.period, 1.0),
                        self.frequency)  # fmt: skip

    def _octave_params(self, prm):
        """`prm` (the kernel's parameter struct) with the octave and clamping fields every
        lattice kernel reads."""
        _runtime.init()
        prm.frequency = self.frequency
        prm.octaves = self.octaves
        prm.lacunarity = self.lacunarity
        prm.gain = self.gain
        prm.f_min = self.f_min
        prm.f_max = self.f_max
        return prm

    def _launch3(self, points, normals, fu, fv, filtered: int, mode: str, values, dev: str):
        """Launch the kernel on vec3 arrays (absent inputs: length-1 placeholders)."""
        raise NotImplementedError

    def constructor_args(self) -> dict:
        """The constructor's arguments as this noise holds them (what `Fractal` copies per
        octave)."""
        return {name: getattr(self, name) for name in inspect.signature(type(self)).parameters}

    def outputs(self, mode: str = "solid") -> tuple[str, ...]:
        """The value alone (no complex form, no analytic gradient)."""
        check_mode(mode)
        return ("value",)

    def _still(self, clock) -> None:
        """An ArgumentError naming `time` for a clock: lattice noise does not animate."""
        if clock is not None:
            raise ArgumentError(
                "time", f"{type(self).__name__} does not animate (Gabor noise does)"
            )

    def _evaluate(self, points, normals, footprint, mode: str, device, output: str, clock=None):
        """Noise values at points, clamped per octave when a footprint is given.

        Parameters
        ----------
        points : (N, 3) float, or (N, 2) in planar mode
        normals : (N, 3) float, required in surface mode
        footprint : (N, 3, 2) float, or (N, 2, 2) in planar mode, optional
            Columns are the 1-sigma axes of the Gaussian pixel filter in noise space.
            None evaluates the unclamped noise.
        mode : {"planar", "solid", "surface"}
        device : Warp device name; None means CUDA when present, else every CPU core.
        output : "value" (the only output this noise defines: `outputs`)

        Returns
        -------
        values : (N,) float32
        """
        self._still(clock)
        if self.period is None:
            pts, nrm, fp = prepare_inputs(points, normals, footprint, mode, np.float32)
        else:  # reduced into the first period in float64, then rounded once
            pts, nrm, fp = prepare_inputs(points, normals, footprint, mode, np.float64)
            pts = wrap_points(pts, self.period).astype(np.float32)
            fp = None if fp is None else fp.astype(np.float32)
        dev = _runtime.resolve_device(device)
        n = pts.shape[0]
        if n == 0:
            return np.zeros(0, dtype=np.float32)
        values = wp.empty(n, dtype=wp.float32, device=dev)
        inputs = device_inputs(pts, nrm if self.reads_normals else None, fp, dev)
        self._launch3(*inputs, int(fp is not None), mode, values, dev)
        return values.numpy()

    def _launch(self, ctx: EvalContext, values):
        """Noise values on device arrays (`warp_kernels.noise.Noise.launch`).

        Planar points and footprints may be vec2 (lifted to z = 0 on the device) or vec3;
        surface-mode normals, where they are read, are normalised in float64 first, as
        `evaluate` does.
        """
        self._still(ctx.clock)
        dev = ctx.device
        n = ctx.points.shape[0]
        if values is None:
            values = wp.empty(n, dtype=wp.float32, device=dev)
        if n == 0:
            return values
        placeholder = wp.zeros(1, dtype=wp.vec3, device=dev)
        normals = placeholder
        if self.reads_normals and ctx.mode == "surface":
            if ctx.normals is None:
                raise ArgumentError("normals", "required in surface mode")
            normals = mapping.unit_normals(ctx.normals, dev)
        filtered = int(ctx.footprint_u is not None)
        fu = mapping.lift3(ctx.footprint_u, dev) if filtered else placeholder
        fv = mapping.lift3(ctx.footprint_v, dev) if filtered else placeholder
        points = mapping.lift3(ctx.points, dev)
        self._launch3(points, normals, fu, fv, filtered, ctx.mode, values, dev)
        return values

    def gradient_variance(self, mode: str = "solid", truncated: bool = False) -> float:
        """Not defined: this noise has no gradient output."""
        raise no_gradient(self)

    def has_spectrum(self) -> bool:
        return False

    def power_spectrum(self, xi) -> np.ndarray:
        raise no_spectrum(self)

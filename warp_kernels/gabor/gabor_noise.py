"""`GaborNoise`: the host class of the Gabor noise, its checked and device entry points
and its analytic statistics.

`evaluate` checks host arrays and runs them through the device (in one launch on the CPU,
whose memory the device's is; in chunks through the staging lanes on CUDA); `launch` runs
the kernels on device arrays (`kernels.kernel_table`); the statistics come from
`analytic` in closed form, which the tests hold the kernels to. A clock (time, loop,
shutter: `animation`) turns the impulses' phases and moves the pattern; the still noise's
parameters are cached per dimension, a frame's are a copy with its clock's fields set.
"""

from __future__ import annotations

import math

import numpy as np
import warp as wp

from .. import _runtime, analytic, animation, coherence
from .._runtime.staging import STAGING, output_dtype, rows_contiguous, size_class
from ..args import (
    GABOR_RANGES,
    MODES,
    VALUE_ERRORS,
    ArgumentError,
    as_float,
    check_choice,
    check_direction,
    check_float,
    check_inputs,
    check_mode,
    check_seed,
    fold_seed,
    value_error,
)
from ..noise import (
    KIND_COMPLEX,
    OUTPUTS,
    SCALAR_OUTPUTS,
    EvalContext,
    NoiseBase,
    output_kind,
    output_width,
)
from ..period import check_period, wrap_points
from . import kernels
from .impulses import SPECTRUM_IDS, GaborParams, poisson_cdf_head

# points per chunk of evaluate() on CUDA: copies of one chunk overlap the kernel of another
EVAL_CHUNK = 1 << 20


class GaborNoise(NoiseBase):
    """Random-phase Gabor noise (Eqn 10) with analytic filtering of Gaussian footprints.

    Parameters
    ----------
    frequency : float
        F0, cycles per unit of noise space.
    bandwidth : float
        B in octaves; sets the kernel width a (`analytic.gaussian_width`).
    impulses : float
        Expected impulses inside one kernel's support; lambda follows from it.
    spectrum : {"isotropic", "anisotropic", "hybrid", "band", "spread"}
        The frequency distribution of the kernels.
    direction : (3,) float
        Axis of the anisotropic, hybrid and spread spectra (planar mode uses x, y).
    angle : float
        Half-angle of the spread spectrum's cone, radians.
    truncation : float
        t in (0, 1): kernels are cut where their envelope falls below t.
    seed : int
        Selects the realisation.
    period : float or sequence of float, optional
        Makes the noise repeat exactly with this period along each axis.
    band : float
        Width in octaves of the `band` spectrum's spread of |omega| around F0.
    speed : float
        E|k_i| in [0, 64]: how many cycles per loop an impulse's phase turns, on average,
        in an evaluation with a time (`animation`); 0 keeps the phases still.
    drift : (3,) float, optional
        The pattern's velocity v, noise units per unit of time: a frame at t is the noise
        at x - v t (planar mode reads x, y). It loops exactly where v T is a multiple of
        the period.
    """

    def __init__(
        self,
        frequency: float = 4.0,
        bandwidth: float = 1.0,
        impulses: float = 16.0,
        spectrum: str = "isotropic",
        direction=(1.0, 0.0, 0.0),
        angle: float = 0.5,
        truncation: float = 0.05,
        seed: int = 0,
        period=None,
        band: float = 1.0,
        speed: float = 0.0,
        drift=None,
    ):
        self.frequency = check_float("frequency", frequency, *GABOR_RANGES["frequency"])
        self.bandwidth = check_float("bandwidth", bandwidth, *GABOR_RANGES["bandwidth"])
        self.impulses = check_float("impulses", impulses, *GABOR_RANGES["impulses"])
        self.spectrum = check_choice("spectrum", spectrum, tuple(SPECTRUM_IDS))
        self.direction = check_direction("direction", direction)
        if spectrum == "spread":  # only the spread spectrum's cone reads the angle
            self.angle = check_float("angle", angle, *GABOR_RANGES["angle"])
        else:
            self.angle = as_float("angle", angle)
        if not math.isfinite(self.angle):
            raise ArgumentError("angle", "must be finite")
        self.truncation = check_float("truncation", truncation, *GABOR_RANGES["truncation"])
        self.seed = check_seed(seed)
        self.band = check_float("band", band, *GABOR_RANGES["band"])
        self.period = check_period(period)
        self.speed = animation.check_speed(speed)
        self.drift = animation.check_drift(drift)

        self.a = analytic.gaussian_width(self.frequency, self.bandwidth)
        self.radius = analytic.kernel_radius(self.a, self.truncation)
        self._params: dict[int, GaborParams] = {}

    # -- parameters for the kernels -----------------------------------------------------

    def lam(self, dim: int) -> float:
        """Impulse density lambda of the n-dimensional noise (n = 2 planar, 3 otherwise)."""
        return analytic.impulse_density(self.impulses, self.a, self.truncation, dim)

    def _cells(self, dim: int) -> tuple[np.ndarray, np.ndarray]:
        """Cell sizes >= r; with a period each axis holds a whole number of cells."""
        cell = np.full(3, self.radius)
        counts = np.zeros(3, dtype=np.int32)
        if self.period is not None:
            for k in range(dim):
                if self.period[k] > 0:
                    counts[k] = max(1, int(math.floor(self.period[k] / self.radius)))
                    cell[k] = self.period[k] / counts[k]
        return cell, counts

    def params(self, dim: int, clock: animation.Clock | None = None) -> GaborParams:
        """The kernels' parameters of the dim-D noise (cached), or of one frame: a copy
        whose clock fields (`_set_clock`) are the frame's."""
        if clock is not None:
            prm = self._make_params(dim)
            self._set_clock(prm, dim, clock)
            return prm
        if dim not in self._params:
            self._params[dim] = self._make_params(dim)
        return self._params[dim]

    def _set_clock(self, prm: GaborParams, dim: int, clock: animation.Clock) -> None:
        """A frame's fields: tau = frac(t / T), blur = pi s / T, the drift's shift v t
        (reduced into the period along repeating axes, in float64), and whether the
        phases turn at all."""
        prm.turning = int(self.speed > 0.0)
        prm.tau = clock.tau
        prm.blur = math.pi * clock.shutter / clock.loop
        shift = self.drift * clock.time
        if dim == 2:
            shift[2] = 0.0
        if self.period is not None:
            per = self.period
            shift = np.where(per > 0, np.mod(shift, np.where(per > 0, per, 1.0)), shift)
        prm.shift = wp.vec3(*shift)

    def _make_params(self, dim: int) -> GaborParams:
        _runtime.init()
        prm = GaborParams()
        prm.p = analytic.envelope_variance(self.a)
        prm.inv_p = 1.0 / prm.p
        prm.frequency = self.frequency
        prm.freq_min = self.frequency * (
            2.0 ** (-0.5 * self.band) if self.spectrum == "band" else 1.0
        )
        prm.spectrum = SPECTRUM_IDS[self.spectrum]
        d = self.direction
        prm.direction = wp.vec3(*d)
        t1, t2 = analytic.tangent_frame(d)
        prm.frame_u = wp.vec3(*t1)
        prm.frame_v = wp.vec3(*t2)
        if dim == 2 and np.hypot(d[0], d[1]) < 1e-12 and self.spectrum != "isotropic":
            raise ArgumentError("direction", "planar mode needs a direction with an x or y part")
        prm.base_angle = math.atan2(d[1], d[0])
        prm.direction2 = wp.vec2(math.cos(prm.base_angle), math.sin(prm.base_angle))
        prm.angle = self.angle
        prm.cos_angle = math.cos(self.angle)
        prm.band = self.band
        cell, counts = self._cells(dim)
        prm.cell = wp.vec3(*cell)
        prm.inv_cell = wp.vec3(*(1.0 / cell))
        prm.period_cells = wp.vec3i(*[int(c) for c in counts])
        prm.cell_mean = self.lam(dim) * float(np.prod(cell[:dim]))
        head, prm.p_7 = poisson_cdf_head(prm.cell_mean)
        prm.cdf_lo = wp.vec4(*head[:4])
        prm.cdf_hi = wp.vec4(*head[4:])
        prm.q_max = -2.0 * math.log(self.truncation)
        prm.q_max_p = prm.q_max * prm.p
        prm.neg_half_inv_p = -0.5 / prm.p
        # along the normal of a flat support it reaches sqrt(q_max p) = r
        prm.slab_reach = math.sqrt(prm.q_max * prm.p) + 0.5 * float(np.linalg.norm(cell))
        prm.truncation = self.truncation
        prm.seed = fold_seed(self.seed)
        # the still noise's clock: no turn, no blur, no shift
        prm.speed = self.speed
        q = animation.geometric_ratio(self.speed)
        prm.inv_log_q = 1.0 / math.log(q) if q > 0.0 else 0.0
        prm.turning = 0
        prm.tau = 0.0
        prm.blur = 0.0
        prm.shift = wp.vec3(0.0)
        return prm

    # -- evaluation ----------------------------------------------------------------------

    def outputs(self, mode: str = "solid") -> tuple[str, ...]:
        """Every output of `noise.OUTPUTS`, in every mode, filtered and unfiltered."""
        check_mode(mode)
        return OUTPUTS

    def _evaluate(self, points, normals, footprint, mode: str, device, output: str, clock=None):
        """Noise values (or another output) at points (`evaluate`, its mode and output
        checked).

        Parameters
        ----------
        points : (N, 3) float, or (N, 2) in planar mode
        normals : (N, 3) float, required in surface mode
        footprint : (N, 3, 2) float, or (N, 2, 2) in planar mode, optional
            Columns are the 1-sigma axes of a Gaussian pixel filter in noise space
            (Sigma_f = J J^T). None evaluates the unfiltered noise.
        mode : {"planar", "solid", "surface"}
        device : Warp device name; None means CUDA when present, else every CPU core.
        output : one of `noise.OUTPUTS` (see `launch` for what each is, filtered)
        clock : `animation.Clock` of the frame, or None (the still noise)

        Returns
        -------
        values : (N,) float32; (N, 3) float32 for `gradient` in solid mode, (N, 2) in
            planar mode and in surface mode (tangent frame of the normal)
        """
        dev = _runtime.resolve_device(device)
        host = self._host_inputs(points, normals, footprint, mode, dev)
        if host[0].shape[0] == 0:
            return np.empty(_output_shape(0, output, mode), dtype=np.float32)
        if dev.startswith("cpu"):
            return self._evaluate_resident(host, mode, dev, output, clock=clock)
        return self._evaluate_streamed(host, mode, dev, output=output, clock=clock)

    def evaluate_complex(
        self, points, normals=None, footprint=None, mode: str = "solid", device=None, clock=None
    ) -> np.ndarray:
        """The complex noise z at points as (N, 2) float32 (Re z, Im z): `value` and
        `quadrature` of one complex launch on the CPU (two passes on CUDA). What octave
        sums add before reading the phase, intensity and profiles off the sum."""
        check_mode(mode)
        dev = _runtime.resolve_device(device)
        host = self._host_inputs(points, normals, footprint, mode, dev)
        n = host[0].shape[0]
        z = np.empty((n, 2), dtype=np.float32)
        if n == 0:
            return z
        if dev.startswith("cpu"):
            scratch = wp.array(z, dtype=wp.vec2, device=dev, copy=False)
            self._evaluate_resident(host, mode, dev, "quadrature", scratch=scratch, clock=clock)
            return z
        z[:, 0] = self._evaluate_streamed(host, mode, dev, output="value", clock=clock)
        z[:, 1] = self._evaluate_streamed(host, mode, dev, output="quadrature", clock=clock)
        return z

    def _host_inputs(self, points, normals, footprint, mode: str, dev: str) -> list:
        """[points (N, d), normals (N, 3) or None, footprint (N, d, 2) or None], float32, as
        the evaluation paths read them: rows contiguous on the CPU, any strides on CUDA."""
        # float32 throughout (what the kernels read): no float64 copies of float32 input.
        # On CUDA the values are tested by the staging kernel, on the device; on the CPU (and
        # for periodic noise, whose points are reduced here) by one pass in numpy.
        on_host = dev.startswith("cpu") or self.period is not None
        pts, nrm, _, fp = check_inputs(points, normals, footprint, mode, np.float32, on_host)
        if self.period is not None:  # reduced into the first period (`period.wrap_points`)
            pts = wrap_points(np.asarray(points, dtype=np.float64), self.period)
        host = [np.asarray(pts, dtype=np.float32)]
        host.append(nrm if mode == "surface" else None)
        host.append(fp)  # (N, d, 2) as given
        if dev.startswith("cpu"):  # Warp arrays alias the host's rows: any row stride
            host = [None if a is None else rows_contiguous(a) for a in host]
        # on CUDA the lanes copy each chunk into their staging buffers: strided input (the
        # fields of a structured array) needs no contiguous copy first
        return host

    @staticmethod
    def _vector_types(mode: str) -> list:
        vec = wp.vec2 if mode == "planar" else wp.vec3
        return [vec, wp.vec3, vec]  # points, normals, footprint columns

    def _evaluate_resident(
        self, host, mode: str, device: str, output="value", scratch=None, clock=None
    ) -> np.ndarray:
        """One launch on Warp arrays that alias the host's (the CPU's memory is the device's)."""
        n = host[0].shape[0]
        pts, nrm, fp = host
        if fp is not None:  # the footprint as one (N, 2, d) array: each column contiguous
            fp = np.ascontiguousarray(np.swapaxes(fp, 1, 2))
        vec, _, _ = self._vector_types(mode)
        kw = {"points": wp.array(pts, dtype=vec, device=device, copy=False)}
        if nrm is not None:
            kw["normals"] = wp.array(nrm, dtype=wp.vec3, device=device, copy=False)
        if fp is not None:
            both = wp.array(fp, dtype=vec, device=device, copy=False)
            kw["footprint_u"], kw["footprint_v"] = both[:, 0], both[:, 1]
        values = np.empty(_output_shape(n, output, mode), dtype=np.float32)
        out = wp.array(values, dtype=output_dtype(output, mode), device=device, copy=False)
        ctx = EvalContext(
            **kw, mode=mode, output=output, device=device, scratch=scratch, clock=clock
        )
        self.launch(ctx, out)
        return values

    def _evaluate_streamed(
        self,
        host,
        mode: str,
        device: str,
        chunk: int = EVAL_CHUNK,
        output: str = "value",
        clock=None,
    ):
        """Chunks through two lanes (`staging.StagingLane`), so that one lane's copies overlap the
        other's kernels; the inputs' values are tested on the device (`staging.stage_check_kernel`),
        so the host only copies: the fields of one array of records (a structured .npy body's)
        as each chunk's rows of bytes in one piece (`_runtime.record_rows`), else array by
        array. Runs on the CPU too (no streams or pinned memory; staging and device buffers
        are the same), where tests hold it to the resident path.

        host : [points (N, d), normals (N, 3) or None, footprint (N, d, 2) or None] float32,
            any strides, values not yet tested.
        """
        n = host[0].shape[0]
        values = np.empty(_output_shape(n, output, mode), dtype=np.float32)
        if n == 0:
            return values
        kernels.load(device)
        size = min(chunk, n)
        shape = (mode, host[1] is not None, host[2] is not None, output_kind(output))
        lanes = [
            STAGING.acquire(device, shape, size_class(size, chunk))
            for _ in range(2 if n > size else 1)
        ]
        pending = [None] * len(lanes)
        records = _runtime.record_rows(host)  # fields of one array of records: copied whole
        if records is not None:
            rows, stride, offsets = records
            width = len(rows) - (n - 1) * stride  # one row's span, first field to last
        try:
            for lane in lanes:
                lane.reset_flags()

            def finish(i):
                if pending[i] is not None:
                    lanes[i].wait()
                    start, stop = pending[i]
                    _runtime.copy_rows(values[start:stop], lanes[i].out_np[: stop - start])
                    pending[i] = None

            for k, start in enumerate(range(0, n, size)):
                i = k % len(lanes)
                finish(i)  # the lane's buffers are free again
                lane = lanes[i]
                stop = min(n, start + size)
                m = stop - start
                pts, nrm, fp = host
                if records is not None:
                    span = (m - 1) * stride + width
                    lane.upload_records(
                        rows[start * stride : start * stride + span], m, stride, offsets
                    )
                else:
                    lane.upload(
                        pts[start:stop],
                        None if nrm is None else nrm[start:stop],
                        None if fp is None else fp[start:stop],  # rows of J, (m, d, 2)
                    )
                kw = lane.kernel_inputs(m)
                lane.check(m)
                ctx = EvalContext(
                    **kw,
                    mode=mode,
                    output=output,
                    device=device,
                    stream=lane.stream,
                    scratch=lane.scratch,
                    clock=clock,
                )
                self.launch(ctx, lane.out[:m])
                lane.download(m)
                pending[i] = (start, stop)
            for i in range(len(lanes)):
                finish(i)
            flags = np.zeros(len(VALUE_ERRORS), dtype=bool)
            for lane in lanes:
                flags |= lane.read_flags()
        finally:
            for lane in lanes:
                lane.wait()  # nothing of this call in flight when the next one takes it
                STAGING.release(lane)
        if flags.any():
            raise value_error(int(np.argmax(flags)))
        return values

    def _launch(self, ctx: EvalContext, values):
        """Evaluate on Warp arrays already on the device, with no host round trip
        (`launch`, its mode and output checked, its device resolved).

        For callers whose points are made on the device (the renderer's hits). Arrays are
        not checked beyond their dtype; `evaluate` is the checked entry point.

        Parameters
        ----------
        ctx : the points, normals (surface mode), footprint columns, mode, output, device,
            stream and scratch (`noise.EvalContext`)
        values : wp.array of float32 (N,) to write into, or None to allocate one (for
            `gradient`: of vec3 in solid mode, vec2 in planar and surface mode)

        Returns
        -------
        values : wp.array of float32 (N,), or of vec3 / vec2 for `gradient`

        Outputs
        -------
        The complex noise is z = sum_i c_i exp(-q_i / 2) exp(i (2 pi omega_i'.(x - x_i) +
        phi_i)), every kernel filtered in closed form as the value's (`value` is Re z,
        computed by its own kernel). Filtering is linear, so the filtered z is the filter
        applied to the unfiltered complex noise, and every other output is read off it:
        `quadrature` = Im z, `intensity` = |z|, `phase` = arg z (0 where z = 0), `sine` =
        sin(phase) = Im z / |z|, `square` = sign(Im z) (+1 at 0), `sawtooth` = phase / pi.
        So the filtered phase is the argument of the filtered sum, not the filtered phase:
        where the footprint averages many oscillations, |z| shrinks towards 0 (by the
        variance ratio, `filtered_variance_ratio`, in the mean square) while arg z stays a
        phase in (-pi, pi], of a sum whose terms have been damped by c_i and had their
        frequencies moved to omega_i' = C^-1 P omega_i; the intensity is the modulus of
        that damped sum, below the filtered intensity E_filter|z| (|E z| <= E|z|).
        `gradient` is the gradient of the (filtered) value, term by term
        (`gabor_term_gradient`): the derivative commutes with the filter's
        convolution, so it is also the filtered gradient.

        A clock (`ctx.clock`) evaluates the frame at its time: each term's phase turned by
        k_i tau and its amplitude times the shutter's sinc(pi k_i s / T), the points moved
        by -v t (`animation`); every output and the filter follow from the terms.
        """
        mode, output, stream, dev = ctx.mode, ctx.output, ctx.stream, ctx.device
        kind = output_kind(output)
        dim = 2 if mode == "planar" else 3
        n = ctx.points.shape[0]
        if values is None:
            values = wp.empty(n, dtype=output_dtype(output, mode), device=dev)
        if n == 0:
            return values
        if coherence.wants_order(n, dev, stream):
            # incoherent points: evaluated in the Morton order of their cells (a warp's
            # threads then walk the same cells), the results scattered back
            cell = self.params(dim).inv_cell
            return coherence.in_spatial_order(ctx, values, cell, self.launch)
        points, normals, footprint_u, footprint_v = ctx.points, ctx.normals, *ctx.footprint
        vec = wp.vec2 if dim == 2 else wp.vec3
        filtered = int(footprint_u is not None)
        if not filtered:
            footprint_u = footprint_v = wp.zeros(1, dtype=vec, device=dev)  # placeholder
        kernels.load(dev)
        if mode == "surface":
            if normals is None:
                raise ArgumentError("normals", "required in surface mode")
        else:
            normals = wp.zeros(1, dtype=wp.vec3, device=dev)  # placeholder: not read
        prm = self.params(dim, ctx.clock)
        kernel = kernels.kernel_table(dev, prm.turning != 0)[kind][MODES.index(mode)][filtered]
        shared = [prm, float(kernels.MAX_BOX_CELLS)]
        per_point = [points, normals, footprint_u, footprint_v]
        if kind != KIND_COMPLEX:
            _runtime.launch_points(kernel, n, per_point, shared, [values], dev, stream)
            return values
        z = wp.empty(n, dtype=wp.vec2, device=dev) if ctx.scratch is None else ctx.scratch[:n]
        _runtime.launch_points(kernel, n, per_point, shared, [z], dev, stream)
        code = SCALAR_OUTPUTS.index(output)
        _runtime.launch_points(kernels.gabor_phasor_kernel, n, [z], [code], [values], dev, stream)
        return values

    def impulses_in_cells(
        self, cells, dim: int = 3, capacity: int = 128, device="cpu", turns: bool = False
    ):
        """Every impulse of the given cells: (positions (K, 3), omegas (K, 3), phases (K,)),
        and with `turns` their turn rates k_i (K,) float32 (`animation`) too.

        This is what the kernels sum; tests hand it to a slow numpy sum (`reference`).
        """
        cells = np.ascontiguousarray(np.asarray(cells, dtype=np.int32).reshape(-1, 3))
        dev = _runtime.resolve_device(device)
        prm = self.params(dim)
        m = len(cells)
        counts = wp.zeros(m, dtype=wp.int32, device=dev)
        pos = wp.zeros((m, capacity), dtype=wp.vec3, device=dev)
        om = wp.zeros((m, capacity), dtype=wp.vec3, device=dev)
        ph = wp.zeros((m, capacity), dtype=wp.float32, device=dev)
        k = wp.zeros((m, capacity), dtype=wp.float32, device=dev)
        wp.launch(
            kernels.gabor_impulses_kernel,
            dim=m,
            inputs=[wp.array(cells, dtype=wp.vec3i, device=dev), int(dim == 2), prm, capacity],
            outputs=[counts, pos, om, ph, k],
            device=dev,
        )
        c = counts.numpy()
        if np.any(c > capacity):
            raise ArgumentError("capacity", "a cell holds more impulses than capacity")
        keep = np.arange(capacity)[None, :] < c[:, None]
        found = pos.numpy()[keep], om.numpy()[keep], ph.numpy()[keep]
        return (*found, k.numpy()[keep]) if turns else found

    # -- analytic ---------------------------------------------------------------------------

    def omega_quadrature(self, dim: int, count: int = 64) -> np.ndarray:
        return analytic.omega_quadrature(
            dim, self.spectrum, self.frequency, self.direction, self.angle, self.band, count
        )

    def variance(self, mode: str = "solid", truncated: bool = False) -> float:
        """Analytic variance of the unfiltered noise (Eqns 8, 11; Eqn 14 for surface).

        `truncated` applies the energy the kernels lose by being cut at t.
        """
        check_mode(mode)
        dim = 2 if mode == "planar" else 3
        if mode == "surface":
            v = analytic.sliced_variance(self.lam(3), self.a)
        else:
            v = analytic.noise_variance(self.lam(dim), self.a, dim)
        return v * (analytic.truncation_loss(self.truncation, dim) if truncated else 1.0)

    def omega_moment(self, dim: int) -> np.ndarray:
        """E[omega omega^T] of the kernels' frequencies (`analytic.omega_second_moment`)."""
        return analytic.omega_second_moment(
            dim, self.spectrum, self.frequency, self.direction, self.angle, self.band
        )

    def gradient_covariance(self, mode: str = "solid", truncated: bool = False) -> np.ndarray:
        """E[grad n grad n^T] of the unfiltered noise (`analytic.gradient_covariance`):
        (3, 3) in solid mode, (2, 2) planar; surface mode has no frame-free one (its
        gradient lives in each normal's tangent frame: see `gradient_variance`)."""
        check_mode(mode)
        if mode == "surface":
            raise ArgumentError("mode", "the surface gradient has no covariance of its own")
        dim = 2 if mode == "planar" else 3
        t = self.truncation if truncated else None
        return analytic.gradient_covariance(self.lam(dim), self.a, self.omega_moment(dim), t)

    def gradient_variance(
        self, mode: str = "solid", truncated: bool = False, *, normal=None
    ) -> float:
        """E|grad n|^2 of the unfiltered noise: 4 pi^2 int |xi|^2 S(xi) dxi, in closed form
        sigma_n^2 (n pi a^2 + 4 pi^2 E|omega|^2) (`analytic.gradient_covariance`).

        Surface mode: the tangential gradient of the solid noise sliced by the plane,
        E|P_n grad n|^2 = tr(P_n Sigma_g P_n) for `normal`, or its mean over normals
        uniform on the sphere, (2/3) tr Sigma_g, when no normal is given. `truncated`
        applies what the kernels lose by being cut at t (the kernels' jump at the cut is
        not part of the gradient, which is that of the smooth part inside the support).
        """
        check_mode(mode)
        if mode != "surface":
            return float(np.trace(self.gradient_covariance(mode, truncated)))
        return analytic.tangential_variance(self.gradient_covariance("solid", truncated), normal)

    def has_spectrum(self) -> bool:
        return True

    def power_spectrum(self, xi) -> np.ndarray:
        """Analytic S(xi) (Eqns 9, 12) at frequencies xi (M, n): n = 2 planar, 3 solid."""
        xi = np.atleast_2d(np.asarray(xi, dtype=np.float64))
        if xi.ndim != 2 or xi.shape[1] not in (2, 3):
            raise ArgumentError("xi", f"expected shape (M, 2) or (M, 3), got {xi.shape}")
        dim = xi.shape[1]
        return analytic.power_spectrum(xi, self.lam(dim), self.a, self.omega_quadrature(dim))

    def filtered_variance_ratio(self, footprint, mode: str = "solid") -> float:
        """Analytic variance of the filtered noise over the unfiltered one, one footprint."""
        dim = 2 if mode == "planar" else 3
        return analytic.filtered_variance_ratio(
            self.a, np.asarray(footprint, dtype=np.float64), self.omega_quadrature(dim)
        )


def _output_shape(n: int, output: str, mode: str) -> tuple:
    """The shape of `evaluate`'s result for n points."""
    width = output_width(output, mode)
    return (n,) if output != "gradient" else (n, width)

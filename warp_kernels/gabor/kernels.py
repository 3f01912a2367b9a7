"""The Gabor noise kernels: one cell loop, specialised per mode, output kind and
filtering, built on first use and cached.

`gabor_kernel` writes the loop once, from small parts each made (and cached) by its own
factory for the options it depends on: a point's support (`_make_support`, by mode and
filtering), one cell's impulses (`_make_cell_sum`) and one impulse's term (`_make_term`,
by dimension, kind and filtering); `wp.static` keeps the lines of one variant, so each
compiles as a hand-written kernel would. `kernel_variants(**options)` is the table of a
set of options (by KIND_*, then MODE_*, then filtered), made once per process the first
time it is asked for (warp.fem's `cache.py` does the same): nothing is built at import.
`load` builds the table a device runs and loads every Warp module it
needs, once, before threads launch from them.
"""

import functools
import math
import sys
import threading
from typing import Any

import warp as wp

from .. import _runtime, coherence
from .._runtime import staging
from ..args import MODES
from ..frame import tangent_basis
from ..noise import KIND_COMPLEX, KIND_GRADIENT, KIND_VALUE, KINDS
from ..phasor import phasor_scalar
from ..turns import cos_turns, sincos_turns
from .filtering import (
    GaborFilter,
    gabor_box_cells,
    gabor_cell_range,
    gabor_footprint,
    gabor_plane_reach,
    gabor_sym_form,
    gabor_sym_mul,
    gabor_term_gradient,
)
from .impulses import (
    MODE_PLANAR,
    MODE_SOLID,
    MODE_SURFACE,
    GaborParams,
    gabor_cell_count,
    gabor_cell_dist2,
    gabor_cell_hash,
    gabor_hash_step,
    gabor_impulse2,
    gabor_impulse3,
    gabor_position,
    gabor_position2,
    gabor_turn,
    gabor_turn_rate,
)

# Past this many cells in one point's neighbourhood the filtered noise is dropped (value
# 0): only footprints hundreds of cells wide get there, where c is negligible for every
# spectrum but the most degenerate (tests/test_gabor_filter.py measures it).
MAX_BOX_CELLS = 1 << 16
TWO_PI = 2.0 * math.pi

# no adjoints (nothing is differentiated); fast intrinsics on CUDA
# the options of both modules, this one's and the animated variants' (ANIMATED_MODULE)
MODULE_OPTIONS = {"enable_backward": False, "fast_math": True}
wp.set_module_options(MODULE_OPTIONS)


def _types(mode: int, kind: int) -> tuple:
    """(point vector, output, accumulator) types of a variant: a gradient in surface mode
    is summed in world coordinates and written in the tangent ones."""
    planar = mode == MODE_PLANAR
    vec = wp.vec2 if planar else wp.vec3
    if kind == KIND_VALUE:
        return vec, float, float
    if kind == KIND_COMPLEX:
        return vec, wp.vec2, wp.vec2
    return vec, (wp.vec3 if mode == MODE_SOLID else wp.vec2), vec


@functools.cache
def _make_term(planar: bool, kind: int, filtered: bool, animated: bool):
    """The term one impulse adds, of one kind (KIND_*): its value, its complex kernel or
    its gradient, filtered or not; 2D impulses in planar mode; `animated`: its phase
    turned and its amplitude blurred by the frame's clock (`animation`), a variant of its
    own so that the still noise pays nothing for it."""
    value = kind == KIND_VALUE
    phasor = kind == KIND_COMPLEX

    @wp.func
    def gabor_term(
        prm: GaborParams, f: GaborFilter, rd: Any, qp: float, h: wp.uint32, m: int, total: Any
    ):
        # impulse m of the cell with hash h, at x - x_i = d with rd = R d and q p = d.(R d)
        if wp.static(planar):
            imp2, s = gabor_impulse2(prm, h, m)
            omega = wp.vec2(imp2[0], imp2[1])
            phase = imp2[2]
        else:
            imp, s = gabor_impulse3(prm, h, m)
            omega = wp.vec3(imp[0], imp[1], imp[2])
            phase = imp[3]
        # c / kappa exp(-q / 2) in one exponential; omega'.d = omega.(R d)
        e = qp * prm.neg_half_inv_p
        if wp.static(filtered):
            e = e + gabor_sym_form(f.k_diag, f.k_off2, omega)
        amplitude = wp.exp(e)
        if wp.static(animated):
            # a frame: the phase turned k_i tau, the shutter's sinc (`animation`)
            turn = gabor_turn(prm, s)
            phase = phase + turn[0]
            amplitude = amplitude * turn[1]
        theta = wp.dot(omega, rd) + phase  # in turns
        if wp.static(value):
            return total + amplitude * cos_turns(theta)
        elif wp.static(phasor):
            return total + amplitude * sincos_turns(theta)
        else:
            omega_f = omega
            if wp.static(filtered):
                omega_f = gabor_sym_mul(f.r_diag, f.r_off, omega)
            return total + gabor_term_gradient(rd, omega_f, amplitude, theta, prm.inv_p)

    return gabor_term


@functools.cache
def _make_cell_sum(planar: bool, kind: int, filtered: bool, animated: bool):
    """The terms of one cell's impulses that reach the point, added to `total`."""
    term = _make_term(planar, kind, filtered, animated)

    @wp.func
    def gabor_cell_sum(
        prm: GaborParams, f: GaborFilter, frac: wp.vec3, offset: wp.vec3, h: wp.uint32, total: Any
    ):
        count = gabor_cell_count(prm, h)
        # x - x_i = (frac - offset) cell - (b - 1) cell = corner - b cell:
        # cell-relative, so float32 holds far from the origin
        corner = wp.cw_mul(frac - offset + wp.vec3(1.0), prm.cell)
        if wp.static(planar):
            corner2 = wp.vec2(corner[0], corner[1])
            cell2 = wp.vec2(prm.cell[0], prm.cell[1])
        s = h  # positions: the cell's stream, 2 or 3 numbers an impulse
        for m in range(count):
            if wp.static(planar):
                b2, s = gabor_position2(s)
                d = corner2 - wp.cw_mul(b2, cell2)
            else:
                b, s = gabor_position(s)
                d = corner - wp.cw_mul(b, prm.cell)
            d2 = wp.dot(d, d)
            if d2 > f.reach2:
                continue  # outside the support's bounding sphere: no need for q
            # q p = d^T (p C^-1) d = d.(R d); unfiltered R = I
            rd = d
            qp = d2
            if wp.static(filtered):
                rd = gabor_sym_mul(f.r_diag, f.r_off, d)
                qp = wp.dot(d, rd)
            if qp > prm.q_max_p:
                continue
            total = term(prm, f, rd, qp, h, m, total)
        return total

    return gabor_cell_sum


@functools.cache
def _make_support(mode: int, filtered: bool):
    """A point's footprint reduced to what the cell loop needs: the filter, the plane a
    flat support lies in and how far it reaches from it (none: reach 1e30), and the
    tangent frame (t1, t2) of a surface point (zero elsewhere)."""
    planar = mode == MODE_PLANAR
    surface = mode == MODE_SURFACE
    vec = wp.vec2 if planar else wp.vec3

    @wp.func
    def gabor_support(
        prm: GaborParams,
        tid: int,
        normals: wp.array(dtype=wp.vec3),
        footprint_u: wp.array(dtype=vec),
        footprint_v: wp.array(dtype=vec),
    ):
        plane_n = wp.vec3(0.0)
        plane_reach = float(1.0e30)
        t1 = wp.vec3(0.0)
        t2 = wp.vec3(0.0)
        if wp.static(surface):
            n = wp.normalize(normals[tid])
            t1, t2 = tangent_basis(n)
            # the footprint's tangential part, in world coordinates (its normal part, if
            # any, is dropped)
            j0 = wp.vec3(0.0)
            j1 = wp.vec3(0.0)
            if wp.static(filtered):
                ju = footprint_u[tid]
                jv = footprint_v[tid]
                j0 = t1 * wp.dot(t1, ju) + t2 * wp.dot(t2, ju)
                j1 = t1 * wp.dot(t1, jv) + t2 * wp.dot(t2, jv)
            f = gabor_footprint(prm, j0, j1, mode)
            # the slice reaches r along its normal, as a flat support does
            plane_n = n
            plane_reach = prm.slab_reach
        else:
            j0 = vec(0.0)
            j1 = vec(0.0)
            if wp.static(filtered):
                j0 = footprint_u[tid]
                j1 = footprint_v[tid]
            if wp.static(planar):
                f = gabor_footprint(
                    prm, wp.vec3(j0[0], j0[1], 0.0), wp.vec3(j1[0], j1[1], 0.0), mode
                )
            else:
                f = gabor_footprint(prm, j0, j1, mode)
                plane = gabor_plane_reach(prm, j0, j1)
                plane_n = wp.vec3(plane[0], plane[1], plane[2])
                plane_reach = plane[3]
        return f, plane_n, plane_reach, t1, t2

    return gabor_support


def gabor_kernel(
    mode: int,
    kind: int = KIND_VALUE,
    filtered: bool = True,
    name: str | None = None,
    animated: bool = False,
    **options,
):
    """The noise kernel of one mode (MODE_*) and kind (KIND_*): the point's support
    (`_make_support`), the box of cells it reaches, and each cell's terms
    (`_make_cell_sum`, `_make_term`).

    `wp.static` keeps only the mode's lines, so each variant compiles as a hand-written
    kernel would. What differs between modes is the footprint and the cells, not the
    impulse's term:
    - surface mode slices every kernel with the tangent plane (Sec. 2, Eqn 2): the slice
      weight w^s = exp(-pi a^2 dn^2) = exp(-dn^2 / 2p), the phase shift 2 pi dn (omega.n)
      and the sliced kernel's filtered form in the plane's coordinates xs add up, per
      impulse, to the solid kernel's filtered form with the footprint's tangential part
      J_t: with (t1, t2, n) orthonormal, C_3^-1 = n n^T / p + T C_2^-1 T^T, so
      d^T C_3^-1 d = dn^2 / p + xs^T C_2^-1 xs, omega'_3.d = omega^s'.xs + dn (omega.n),
      and G (hence c) is the same. So a surface point is a solid point whose footprint
      lost its normal part; unfiltered (J = 0) it is the solid noise at the point. The
      slice shows in the culling: the support is flat, r thick along n;
    - planar mode: z = 0, one layer of cells, two position numbers per impulse;
    - solid mode: a rank-2 footprint's support is flat too, along J0 x J1.

    `filtered` is fixed per variant too: an unfiltered point's q is |d|^2 / p and its
    phase omega.d, without the footprint's forms (its footprint arrays are not read).
    So is `animated` (a frame of turning phases, `animation`): its variants live in a
    module of their own (ANIMATED_MODULE), so that the still noise's module keeps the
    code and the speed it had.

    The kind picks what each impulse adds: its value (KIND_VALUE, written as float32), its
    complex kernel (KIND_COMPLEX, (Re, Im) as vec2) or its gradient (KIND_GRADIENT: vec3 in
    solid mode, vec2 in planar mode and, in surface mode, in the tangent coordinates
    (t1, t2): the world gradient of the sliced noise, projected once per point). The value
    and complex kinds share the amplitude and the phase, so Re z is the value's number.
    """
    planar = mode == MODE_PLANAR
    tangent_gradient = kind == KIND_GRADIENT and mode == MODE_SURFACE
    vec, out_t, acc_t = _types(mode, kind)
    support = _make_support(mode, filtered)
    cell_sum = _make_cell_sum(planar, kind, filtered, animated)

    def kernel(
        points: wp.array(dtype=vec),
        normals: wp.array(dtype=wp.vec3),  # surface mode only
        footprint_u: wp.array(dtype=vec),
        footprint_v: wp.array(dtype=vec),
        prm: GaborParams,
        max_cells: float,
        # outputs
        values: wp.array(dtype=out_t),
    ):
        tid = wp.tid()
        f, plane_n, plane_reach, t1, t2 = support(prm, tid, normals, footprint_u, footprint_v)
        if f.weight <= 0.0:
            values[tid] = out_t(0.0)
            return
        # the point's cell and the box of cells its support reaches (planar: z = 0), the
        # point moved back by the drift's v t (0 for the still noise)
        x = points[tid]
        if wp.static(planar):
            x = x - wp.vec2(prm.shift[0], prm.shift[1])
            xc = wp.vec3(x[0] * prm.inv_cell[0], x[1] * prm.inv_cell[1], 0.0)
        else:
            x = x - prm.shift
            xc = wp.cw_mul(x, prm.inv_cell)
        base = wp.vec3(wp.floor(xc[0]), wp.floor(xc[1]), wp.floor(xc[2]))
        frac = xc - base
        bi = int(base[0])
        bj = int(base[1])
        bk = int(base[2])
        rx = gabor_cell_range(frac[0], f.half[0], prm.inv_cell[0])
        ry = gabor_cell_range(frac[1], f.half[1], prm.inv_cell[1])
        rz = wp.vec2i(0, 0)
        if wp.static(not planar):
            rz = gabor_cell_range(frac[2], f.half[2], prm.inv_cell[2])
        if gabor_box_cells(rx, ry, rz) > max_cells:
            values[tid] = out_t(0.0)
            return
        total = acc_t(0.0)
        seed = wp.uint32(prm.seed)
        for ci in range(rx[0], rx[1] + 1):
            h_i = gabor_hash_step(seed, bi + ci, prm.period_cells[0])
            for cj in range(ry[0], ry[1] + 1):
                h_ij = gabor_hash_step(h_i, bj + cj, prm.period_cells[1])
                for ck in range(rz[0], rz[1] + 1):
                    offset = wp.vec3(float(ci), float(cj), float(ck))
                    # cull cells beyond the support's bounding sphere ...
                    if gabor_cell_dist2(frac, offset, prm.cell) > f.reach2:
                        continue
                    # ... and beyond reach of a flat support's plane
                    if wp.static(not planar):
                        centre = wp.cw_mul(offset + wp.vec3(0.5) - frac, prm.cell)
                        if wp.abs(wp.dot(centre, plane_n)) > plane_reach:
                            continue
                    h = gabor_hash_step(h_ij, bk + ck, prm.period_cells[2])  # gabor_cell_hash
                    total = cell_sum(prm, f, frac, offset, h, total)
        scale = f.kappa * f.weight
        if wp.static(tangent_gradient):
            values[tid] = wp.vec2(wp.dot(total, t1), wp.dot(total, t2)) * scale
        else:
            values[tid] = total * scale

    suffix = ("" if kind == KIND_VALUE else f"_{KINDS[kind]}") + ("_filtered" if filtered else "")
    if animated:
        suffix += "_animated"
        options.setdefault("module", ANIMATED_MODULE)
    # options: `wp.kernel`'s (launch bounds, register caps), for benchmarks of variants
    return wp.kernel(kernel, name=name or f"gabor_{MODES[mode]}{suffix}_kernel", **options)


_tables: dict[tuple, tuple] = {}
# the Warp module of the animated variants (`gabor_kernel(animated=True)`), compiled as
# this one is (fast math: the still frame at t = 0 is the still noise bit for bit)
ANIMATED_MODULE = __name__ + "_animated"
wp.set_module_options(MODULE_OPTIONS, module=ANIMATED_MODULE)
_tables_lock = threading.Lock()


def _make_table(**options) -> tuple:
    return tuple(
        tuple(
            tuple(gabor_kernel(mode, kind, bool(f), **options) for f in (0, 1)) for mode in range(3)
        )
        for kind in (KIND_VALUE, KIND_COMPLEX, KIND_GRADIENT)
    )


def kernel_variants(**options) -> tuple:
    """Every kernel variant, by KIND_*, then MODE_*, then filtered (0, 1), each built by
    `gabor_kernel` with these options (`animated`, `module`, `wp.kernel`'s, ...): built
    the first time these options are asked for, the same table after."""
    key = tuple(sorted(options.items()))
    with _tables_lock:
        table = _tables.get(key)
        if table is None:
            table = _tables[key] = _make_table(**options)
    return table


def kernel_table(device=None, animated: bool = False) -> tuple:
    """The noise kernels every device runs, by KIND_*, MODE_* and filtered: the still
    noise's, or a frame's of turning phases (`animated`)."""
    return kernel_variants(animated=True) if animated else kernel_variants()


def surface_kernel():
    """The filtered surface kernel (value): what renders, bakes and the benchmarks run."""
    return kernel_variants()[KIND_VALUE][MODE_SURFACE][1]


def warp_modules(device=None) -> list:
    """The Warp modules a Gabor noise runs on `device`, with their kernels built: this
    module (the still noise's kernels), the animated variants' module, the staging and the
    spatial order's (all loaded at start-up, before threads launch them)."""
    kernel_variants()
    kernel_variants(animated=True)
    return [sys.modules[__name__], ANIMATED_MODULE, staging, coherence]


def load(device=None) -> None:
    """Compile and load the Gabor kernels once for `device` (before threads launch them)."""
    dev = _runtime.resolve_device(device)
    _runtime.load_modules(warp_modules(dev), dev)


@wp.kernel
def gabor_phasor_kernel(
    z: wp.array(dtype=wp.vec2),
    output: int,
    # outputs
    values: wp.array(dtype=wp.float32),
):
    # the finalisation of the complex variants: one scalar output of z (OUTPUT_*)
    tid = wp.tid()
    values[tid] = phasor_scalar(z[tid], output)


@wp.kernel
def gabor_impulses_kernel(
    cells: wp.array(dtype=wp.vec3i),
    planar: int,
    prm: GaborParams,
    capacity: int,
    # outputs
    counts: wp.array(dtype=wp.int32),
    positions: wp.array2d(dtype=wp.vec3),
    omegas: wp.array2d(dtype=wp.vec3),
    phases: wp.array2d(dtype=wp.float32),
    turns: wp.array2d(dtype=wp.float32),
):
    # the impulses of whole cells, for the numpy reference (tests) and for debugging
    tid = wp.tid()
    c = cells[tid]
    h = gabor_cell_hash(prm, c[0], c[1], c[2])
    count = gabor_cell_count(prm, h)
    counts[tid] = count
    s = h  # the same streams as the noise kernels
    for m in range(wp.min(count, capacity)):
        corner = wp.cw_mul(wp.vec3(float(c[0]), float(c[1]), float(c[2])), prm.cell)
        if planar != 0:
            b2, s = gabor_position2(s)
            pos2 = wp.cw_mul(b2 - wp.vec2(1.0), wp.vec2(prm.cell[0], prm.cell[1]))
            positions[tid, m] = wp.vec3(corner[0] + pos2[0], corner[1] + pos2[1], 0.0)
            imp2, s_imp = gabor_impulse2(prm, h, m)
            omegas[tid, m] = wp.vec3(imp2[0], imp2[1], 0.0)
            phases[tid, m] = TWO_PI * imp2[2]
            turns[tid, m] = gabor_turn_rate(prm, s_imp)
        else:
            b, s = gabor_position(s)
            positions[tid, m] = corner + wp.cw_mul(b - wp.vec3(1.0), prm.cell)
            imp, s_imp = gabor_impulse3(prm, h, m)
            omegas[tid, m] = wp.vec3(imp[0], imp[1], imp[2])
            phases[tid, m] = TWO_PI * imp[3]
            turns[tid, m] = gabor_turn_rate(prm, s_imp)

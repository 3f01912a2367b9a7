"""Spatial order for incoherent points on CUDA: sort, evaluate, scatter back.

A warp's 32 threads run the Gabor cell loop in lock step. Points of one warp that lie in
different cells visit different cells, draw different impulse counts and accept different
impulses, so most lanes idle (the Hopper profile of random points: 8.3 active threads of
32). Sorting the points by the Morton code of their noise cell before the launch gives a
warp neighbouring points: on one H100, 4 M random points of `bench_noise` went from
0.88 to 1.28 G samples/s for the kernel alone (`benchmarks/bench_order.py`).

The order changes nothing but speed: each point's value depends on that point only, and
the values are scattered back to the caller's order. Points that arrive coherent
(a render's pixels, a bake's texels) are launched as they are.
"""

from __future__ import annotations

import contextlib
import sys
import threading
from typing import Any

import warp as wp

from . import _runtime

wp.set_module_options({"enable_backward": False})

# below this many points the sort costs more than the divergence it removes
ORDER_MIN_POINTS = 1 << 16


@wp.func
def coherence_spread3(v: wp.uint32) -> wp.uint32:
    # the low 10 bits of v, two zero bits after each (Morton interleave of three axes)
    v = v & wp.uint32(0x3FF)
    v = (v | (v << wp.uint32(16))) & wp.uint32(0x030000FF)
    v = (v | (v << wp.uint32(8))) & wp.uint32(0x0300F00F)
    v = (v | (v << wp.uint32(4))) & wp.uint32(0x030C30C3)
    v = (v | (v << wp.uint32(2))) & wp.uint32(0x09249249)
    return v


@wp.func
def coherence_spread2(v: wp.uint32) -> wp.uint32:
    # the low 15 bits of v, a zero bit after each (Morton interleave of two axes)
    v = v & wp.uint32(0x7FFF)
    v = (v | (v << wp.uint32(8))) & wp.uint32(0x00FF00FF)
    v = (v | (v << wp.uint32(4))) & wp.uint32(0x0F0F0F0F)
    v = (v | (v << wp.uint32(2))) & wp.uint32(0x33333333)
    v = (v | (v << wp.uint32(1))) & wp.uint32(0x55555555)
    return v


@wp.func
def coherence_cell(x: float, inv_cell: float) -> wp.uint32:
    # the cell index, wrapped: only neighbourhood matters, not uniqueness
    return wp.uint32(wp.int32(wp.floor(x * inv_cell)))


def coherence_keys_kernel(dim: int):
    """The Morton code of each point's noise cell (`dim` axes, interleaved) and the
    identity permutation, for `spatial_order`'s sort."""
    vec = wp.vec3 if dim == 3 else wp.vec2

    def kernel(
        points: wp.array(dtype=vec),
        inv_cell: wp.vec3,
        # outputs
        keys: wp.array(dtype=wp.uint32),
        index: wp.array(dtype=wp.int32),
    ):
        tid = wp.tid()
        x = vec(points[tid])  # (every type named in the body: closures)
        if wp.static(dim == 3):
            keys[tid] = (
                coherence_spread3(coherence_cell(x[0], inv_cell[0]))
                | (coherence_spread3(coherence_cell(x[1], inv_cell[1])) << wp.uint32(1))
                | (coherence_spread3(coherence_cell(x[2], inv_cell[2])) << wp.uint32(2))
            )
        else:
            keys[tid] = coherence_spread2(coherence_cell(x[0], inv_cell[0])) | (
                coherence_spread2(coherence_cell(x[1], inv_cell[1])) << wp.uint32(1)
            )
        index[tid] = tid

    return wp.kernel(kernel, name=f"coherence_keys{dim}_kernel")


coherence_keys3_kernel = coherence_keys_kernel(3)
coherence_keys2_kernel = coherence_keys_kernel(2)


@wp.kernel
def coherence_gather_kernel(
    src: wp.array(dtype=Any),  # noqa: F821 (resolved by the overloads below)
    index: wp.array(dtype=wp.int32),
    dst: wp.array(dtype=Any),  # noqa: F821
):
    i = wp.tid()
    dst[i] = src[index[i]]


@wp.kernel
def coherence_scatter_kernel(
    src: wp.array(dtype=Any),  # noqa: F821
    index: wp.array(dtype=wp.int32),
    dst: wp.array(dtype=Any),  # noqa: F821
):
    i = wp.tid()
    dst[index[i]] = src[i]


_TYPES = (wp.float32, wp.vec2, wp.vec3)
for _t in _TYPES:
    for _k in (coherence_gather_kernel, coherence_scatter_kernel):
        wp.overload(_k, {"src": wp.array(dtype=_t), "dst": wp.array(dtype=_t)})


def load(device=None) -> None:
    """Compile and load this module's kernels once for `device`."""
    _runtime.load_modules([sys.modules[__name__]], _runtime.resolve_device(device))


_local = threading.local()


@contextlib.contextmanager
def coherent_points():
    """Within this block (this thread only), launches take their points as coherent: the
    renderer's hits and the baker's texels are in screen or atlas order already, and a sort
    would cost more than it saves. Thread-local, so concurrent requests do not see it."""
    depth = getattr(_local, "depth", 0)
    _local.depth = depth + 1
    try:
        yield
    finally:
        _local.depth = depth


def wants_order(n: int, device: str, stream) -> bool:
    """Whether `spatial_order` pays for n points: CUDA only (a CPU thread does not
    diverge), not for small launches, not inside `coherent_points`, and only on the
    device's own stream (Warp's sort runs on the current stream, which a caller's stream
    is not)."""
    if device.startswith("cpu") or stream is not None or n < ORDER_MIN_POINTS:
        return False
    return getattr(_local, "depth", 0) == 0


def spatial_order(points: wp.array, inv_cell, device: str) -> wp.array:
    """The permutation that sorts `points` (vec2 or vec3) by the Morton code of their
    noise cell (cell size 1 / inv_cell), as an int32 array of length N."""
    n = points.shape[0]
    planar = points.dtype == wp.vec2
    keys = wp.empty(2 * n, dtype=wp.uint32, device=device)
    index = wp.empty(2 * n, dtype=wp.int32, device=device)
    kernel = coherence_keys2_kernel if planar else coherence_keys3_kernel
    wp.launch(
        kernel,
        dim=n,
        inputs=[points, wp.vec3(*inv_cell)],
        outputs=[keys, index],
        device=device,
    )
    wp.utils.radix_sort_pairs(keys, index, n, end_bit=30)
    return index[:n]


def in_spatial_order(ctx, values, inv_cell, launch) -> wp.array:
    """`launch(sorted_ctx, out)` on the context's points sorted by `spatial_order`, the
    results scattered back into `values` in the caller's order.

    ctx : a `noise.EvalContext` on a resolved device; its per-point arrays (normals,
        footprint columns) travel with the points. `launch` runs inside
        `coherent_points`, so that the noises it calls (an octave sum's octaves) evaluate
        in this order rather than sort again.
    """
    device = ctx.device
    order = spatial_order(ctx.points, inv_cell, device)
    fields = ("points", "normals", "footprint_u", "footprint_v")
    ordered = {f: getattr(ctx, f) for f in fields}
    ordered = {f: None if a is None else gather(a, order, device) for f, a in ordered.items()}
    out = wp.empty(order.shape[0], dtype=values.dtype, device=device)
    with coherent_points():
        launch(ctx.replace(**ordered), out)
    scatter(out, order, values, device)
    wp.synchronize_device(device)
    return values


def gather(a: wp.array, order: wp.array, device: str) -> wp.array:
    """a[order] as a new device array."""
    out = wp.empty(order.shape[0], dtype=a.dtype, device=device)
    wp.launch(
        coherence_gather_kernel, dim=order.shape[0], inputs=[a, order], outputs=[out], device=device
    )
    return out


def scatter(a: wp.array, order: wp.array, out: wp.array, device: str) -> None:
    """out[order] = a."""
    wp.launch(
        coherence_scatter_kernel,
        dim=order.shape[0],
        inputs=[a, order],
        outputs=[out],
        device=device,
    )

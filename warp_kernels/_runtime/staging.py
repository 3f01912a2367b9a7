"""Evaluation from host arrays on CUDA: staging lanes of pinned buffers and streams.

`evaluate()` copies the user's arrays in chunks into pinned host buffers, on to the
device, checks them there (`stage_check_kernel`, what `args.check_inputs` does on the
host) and copies the values back, two lanes at a time so that one lane's copies overlap
the other's kernels. Pinned memory costs milliseconds to allocate, so lanes are kept
between calls in one pool (`STAGING`), shared by every noise that evaluates this way.
Nothing here knows which noise runs between upload and download.
"""

from __future__ import annotations

import threading
from collections import OrderedDict

import numpy as np
import warp as wp

from ..args import MIN_NORMAL_LENGTH, VALUE_ERRORS
from ..noise import KIND_COMPLEX, KIND_GRADIENT, KIND_VALUE
from . import copy_rows, launch_points

# no adjoints: nothing here is differentiated
wp.set_module_options({"enable_backward": False, "fast_math": True})


def stage_check_kernel(planar: bool):
    """Checks one chunk of evaluate()'s inputs on the device and lays them out for
    the noise kernels: the host copies the user's arrays as they are (points (m, d), normals
    (m, 3), footprint rows (m, 2d) = J row-major) and this pass does what `check_inputs`
    does with values=True, one flag per `args.VALUE_ERRORS` entry, plus the footprint's
    split into its columns. A flagged value is replaced by a harmless one (0, or the
    normal (0, 0, 1)) so that the noise kernel that follows only sees what it expects;
    the host raises after the chunk's results are back and returns none of them."""
    vec = wp.vec2 if planar else wp.vec3
    dim = 2 if planar else 3

    def kernel(
        points: wp.array(dtype=vec),  # checked in place
        normals: wp.array(dtype=wp.vec3),  # checked in place, surface mode only
        footprint_rows: wp.array2d(dtype=float),  # filtered only
        footprint_u: wp.array(dtype=vec),  # written: the footprint's columns
        footprint_v: wp.array(dtype=vec),
        surface: int,
        filtered: int,
        min_length: float,
        flags: wp.array(dtype=wp.int32),  # written: 1 where an input failed its test
    ):
        tid = wp.tid()
        if not wp.isfinite(points[tid]):
            flags[0] = 1
            points[tid] = vec(0.0)
        if surface != 0:
            n = normals[tid]
            if not wp.isfinite(n):
                flags[1] = 1
                normals[tid] = wp.vec3(0.0, 0.0, 1.0)
            elif wp.length(n) < min_length:
                flags[2] = 1
                normals[tid] = wp.vec3(0.0, 0.0, 1.0)
        if filtered != 0:
            # row k of J is (u_k, v_k)
            u = vec(0.0)
            v = vec(0.0)
            for k in range(dim):
                u[k] = footprint_rows[tid, 2 * k]
                v[k] = footprint_rows[tid, 2 * k + 1]
            if not (wp.isfinite(u) and wp.isfinite(v)):
                flags[3] = 1
                u = vec(0.0)
                v = vec(0.0)
            footprint_u[tid] = u
            footprint_v[tid] = v

    return wp.kernel(kernel, name=f"stage_check_{dim}d_kernel")


stage_check_planar_kernel = stage_check_kernel(True)
stage_check_solid_kernel = stage_check_kernel(False)


# evaluate()'s staging lanes kept between calls (each holds up to ~80 MB of pinned memory):
# two lanes for each output kind (value, complex, gradient), so that a server answering
# requests for different outputs in turn does not pin new buffers for each
STAGING_KEEP = 6


def size_class(size: int, chunk: int) -> int:
    """Buffer length for chunks of `size` points: the next power of two (so that calls of
    nearby sizes share buffers), never past the chunk length."""
    return min(chunk, 1 << max(12, (size - 1).bit_length()))


def rows_contiguous(a: np.ndarray) -> np.ndarray:
    """`a` when a Warp array can alias it (each row contiguous, rows any stride apart: the
    fields of a structured array), else a C-contiguous copy."""
    inner = a.strides[1:]
    packed = all(s == a.itemsize * int(np.prod(a.shape[k + 2 :])) for k, s in enumerate(inner))
    if a.ndim >= 2 and packed and a.strides[0] > 0 and a.strides[0] % a.itemsize == 0:
        return a
    return np.ascontiguousarray(a)


class StagingLane:
    """One lane of evaluate()'s CUDA path: a stream, pinned host buffers the user's arrays
    are copied into, their device twins, the footprint's columns, the values and the
    value-test flags. Allocating pinned memory costs milliseconds per call, so lanes are
    made once per (device, inputs, size class) and reused (`StagingPool`). On the CPU the
    staging buffers are the device buffers and there is no stream."""

    def __init__(self, device: str, shape: tuple, size: int):
        mode, surface, filtered = shape[:3]
        kind = shape[3] if len(shape) > 3 else KIND_VALUE  # noise.KIND_*
        self.key = (device, shape, size)
        self.cuda = not device.startswith("cpu")
        self.device = device
        self.dim = 2 if mode == "planar" else 3
        self.surface, self.filtered = surface, filtered
        vec = wp.vec2 if mode == "planar" else wp.vec3
        pinned = self.cuda

        def host(shape, dtype):
            return wp.empty(shape, dtype=dtype, device="cpu", pinned=pinned)

        def twin(a):
            return wp.empty(a.shape, dtype=a.dtype, device=device) if self.cuda else a

        self.staged = [
            host(size, vec),
            host(size, wp.vec3) if surface else None,
            host((size, 2 * self.dim), wp.float32) if filtered else None,
        ]
        self.staged_np = [None if a is None else a.numpy() for a in self.staged]
        self.on_device = [None if a is None else twin(a) for a in self.staged]
        self.columns = [wp.empty(size, dtype=vec, device=device) for _ in range(2 * filtered)]
        # the values: float32, or the gradient's vectors; complex outputs go through `scratch`
        out_dtype = wp.float32
        if kind == KIND_GRADIENT:
            out_dtype = wp.vec3 if mode == "solid" else wp.vec2
        self.out_host = host(size, out_dtype)
        self.out_np = self.out_host.numpy()
        self.out = twin(self.out_host)
        self.scratch = (
            wp.empty(size, dtype=wp.vec2, device=device) if kind == KIND_COMPLEX else None
        )
        self.flags_host = host(len(VALUE_ERRORS), wp.int32)
        self.flags = twin(self.flags_host)
        self.stream = wp.Stream(device) if self.cuda else None
        # records copied whole (`upload_records`): pinned bytes and their device twin, grown
        # to the largest chunk of records seen; the chunk's fields as strided views of them
        self.records_host = self.records_device = None
        self.fields = None
        # placeholders for absent inputs (length 1: `launch_points` does not slice)
        self.none_vec = wp.zeros(1, dtype=vec, device=device)
        self.none_n = wp.zeros(1, dtype=wp.vec3, device=device)
        self.none_rows = wp.zeros((1, 2 * self.dim), dtype=wp.float32, device=device)

    def reset_flags(self) -> None:
        self.flags_host.numpy()[:] = 0
        if self.cuda:
            wp.copy(self.flags, self.flags_host, stream=self.stream)

    def upload_records(self, rows: np.ndarray, m: int, stride: int, offsets) -> None:
        """Copy one chunk of records (`record_rows`: rows, the flat bytes of its m rows)
        into pinned bytes and on to the device in one piece; its fields become strided
        views of the device bytes, which `check` and `kernel_inputs` use in place of the
        staging buffers (points, normals, footprint rows in order of `offsets`)."""
        size = len(rows)
        if self.records_host is None or self.records_host.shape[0] < size:
            self.records_host = wp.empty(size, dtype=wp.uint8, device="cpu", pinned=self.cuda)
            self.records_device = (
                wp.empty(size, dtype=wp.uint8, device=self.device)
                if self.cuda
                else self.records_host
            )
        copy_rows(self.records_host.numpy()[:size], rows)
        if self.cuda:
            wp.copy(self.records_device[:size], self.records_host[:size], stream=self.stream)
        base = self.records_device.ptr
        vec = wp.vec2 if self.dim == 2 else wp.vec3
        kinds = [(vec, (m,)), (wp.vec3, (m,)), (wp.float32, (m, 2 * self.dim))]
        self.fields = [
            None
            if off is None
            else wp.array(
                ptr=base + off,
                dtype=dtype,
                shape=shape,
                strides=(stride,) if len(shape) == 1 else (stride, 4),
                device=self.device,
            )
            for off, (dtype, shape) in zip(offsets, kinds, strict=True)
        ]

    def _inputs(self, m: int) -> list:
        """The chunk's points, normals and footprint rows on the device: the record views
        of `upload_records`, else the staging buffers' twins."""
        if self.fields is not None:
            return self.fields
        return [None if a is None else a[:m] for a in self.on_device]

    def upload(self, *arrays) -> None:
        """Copy one chunk's host arrays into the staging buffers and on to the device."""
        self.fields = None
        for a, buf, buf_np, dev_buf in zip(
            arrays, self.staged, self.staged_np, self.on_device, strict=True
        ):
            if a is not None:
                m = a.shape[0]
                # the staging buffer is contiguous: a view of it in the chunk's shape (a
                # footprint (m, d, 2) into its (m, 2d) rows), whatever the chunk's strides
                copy_rows(buf_np[:m].reshape(a.shape), a)
                if self.cuda:
                    wp.copy(dev_buf[:m], buf[:m], stream=self.stream)

    def check(self, m: int) -> None:
        """Test the chunk's values on the device (`stage_check_kernel`)."""
        pts, nrm, rows = self._inputs(m)
        fu, fv = self.columns if self.filtered else (self.none_vec, self.none_vec)
        per_point = [
            pts,
            self.none_n if nrm is None else nrm,
            self.none_rows if rows is None else rows,
            fu[:m] if self.filtered else fu,
            fv[:m] if self.filtered else fv,
        ]
        shared = [int(self.surface), int(self.filtered), MIN_NORMAL_LENGTH, self.flags]
        kernel = stage_check_planar_kernel if self.dim == 2 else stage_check_solid_kernel
        launch_points(kernel, m, per_point, shared, [], self.device, self.stream)

    def kernel_inputs(self, m: int) -> dict:
        """launch() keyword arguments for the chunk's first m points."""
        pts, nrm, _ = self._inputs(m)
        kw = {"points": pts}
        if nrm is not None:
            kw["normals"] = nrm
        if self.filtered:
            kw["footprint_u"], kw["footprint_v"] = self.columns[0][:m], self.columns[1][:m]
        return kw

    def download(self, m: int) -> None:
        if self.cuda:
            wp.copy(self.out_host[:m], self.out[:m], stream=self.stream)

    def wait(self) -> None:
        if self.stream is not None:
            wp.synchronize_stream(self.stream)

    def read_flags(self) -> np.ndarray:
        """Which of `VALUE_ERRORS` this lane's chunks hit (after its last chunk)."""
        if self.cuda:
            wp.copy(self.flags_host, self.flags, stream=self.stream)
            self.wait()
        return self.flags_host.numpy() != 0


class StagingPool:
    """Free staging lanes by (device, inputs, size class), the least recently used dropped
    past STAGING_KEEP; a lane belongs to one call at a time, so threads may evaluate at once."""

    def __init__(self):
        self._lock = threading.Lock()
        self._free: OrderedDict = OrderedDict()  # lane -> None, oldest first

    def acquire(self, device: str, shape: tuple, size: int) -> StagingLane:
        key = (device, shape, size)
        with self._lock:
            for lane in reversed(self._free):  # the most recently used first
                if lane.key == key:
                    del self._free[lane]
                    return lane
        return StagingLane(device, shape, size)

    def release(self, lane: StagingLane) -> None:
        with self._lock:
            self._free[lane] = None
            while len(self._free) > STAGING_KEEP:
                self._free.popitem(last=False)


STAGING = StagingPool()


def output_dtype(output: str, mode: str):
    """The Warp dtype of a launch's values for `output`: float32, or the gradient's
    vectors (vec3 in solid mode, vec2 in planar and surface mode)."""
    if output != "gradient":
        return wp.float32
    return wp.vec3 if mode == "solid" else wp.vec2

"""Warp start-up, device choice and launches split across CPU cores.

Warp's CPU launches run on one thread but release the GIL, so a launch over many points is
cut into contiguous chunks run from a thread pool. Modules are loaded once, before any
thread launches a kernel (`load_modules`), because loading is not safe to race.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import warp as wp

from ..args import ArgumentError

_init_lock = threading.Lock()
_initialized = False
_pool: ThreadPoolExecutor | None = None
_copy_pool: ThreadPoolExecutor | None = None
_loaded: set[tuple[str, str]] = set()

# A CPU chunk: big enough that launch overhead vanishes, small enough to balance cores.
CPU_CHUNK = 4096


def init() -> None:
    """Initialise Warp once, quietly, with the kernel cache where WARP_CACHE_PATH says."""
    global _initialized
    with _init_lock:
        if _initialized:
            return
        wp.config.log_level = wp.LOG_ERROR
        cache = os.environ.get("WARP_CACHE_PATH")
        if cache:
            wp.config.kernel_cache_dir = cache
        wp.init()
        _initialized = True


def cpu_threads() -> int:
    """Worker threads for CPU launches: every core this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def _executor() -> ThreadPoolExecutor:
    global _pool
    with _init_lock:
        if _pool is None:
            _pool = ThreadPoolExecutor(cpu_threads(), thread_name_prefix="gabortex-cpu")
        return _pool


# below this many bytes one thread copies: the pool's hand-off costs more than it saves
COPY_SPLIT_BYTES = 2 << 20
# records whose rows hold more than this many times the fields' own bytes are not copied
# whole (`record_rows`): the gaps would cost more than the fields' strided copies
RECORD_SLACK = 2


def record_rows(arrays: Sequence) -> tuple[np.ndarray, int, list] | None:
    """The bytes that hold every row of `arrays` when they are float32 fields of one array
    of records (rows `stride` bytes apart in one buffer, each row's values packed, as the
    fields of a structured array are): (a flat uint8 view from the first field's first
    value to the last row's last value, the stride, each array's byte offset in a row of
    that span or None where the array is None); else None.

    What lets a chunk of records travel as one contiguous copy (memcpy speed, split across
    threads) where each strided field's copy is several times slower per byte. Arrays in
    separate buffers never qualify: their rows could not lie within one stride.
    """
    present = [a for a in arrays if a is not None]
    if not present or present[0].ndim < 2:
        return None
    n, stride = present[0].shape[0], present[0].strides[0]
    if n == 0 or stride <= 0 or stride % 4:
        return None
    starts = []
    for a in present:
        inner = a.strides[1:]
        packed = all(st == 4 * int(np.prod(a.shape[k + 2 :])) for k, st in enumerate(inner))
        if a.dtype != np.float32 or a.shape[0] != n or a.strides[0] != stride or not packed:
            return None
        starts.append(a.__array_interface__["data"][0])
    low = min(starts)
    width = max(p + a[0].nbytes for p, a in zip(starts, present, strict=True)) - low
    used = sum(a[0].nbytes for a in present)
    if width > stride or any((p - low) % 4 for p in starts) or stride > RECORD_SLACK * used:
        return None
    first = present[starts.index(low)]
    as_bytes = first.reshape(n, -1).view(np.uint8)  # rows of the first field, as bytes
    if as_bytes.strides[0] != stride:  # reshaped into a copy: not the records' own bytes
        return None
    flat = np.lib.stride_tricks.as_strided(
        as_bytes, shape=((n - 1) * stride + width,), strides=(1,)
    )
    offsets = iter(p - low for p in starts)
    return flat, stride, [None if a is None else next(offsets) for a in arrays]


def copy_rows(dst, src) -> None:
    """dst[...] = src for numpy arrays of one shape, large ones split by rows across threads.

    One thread copies host memory at a fraction of what the memory system gives (a few
    GB/s); numpy releases the GIL while it copies plain dtypes, so the rows of a large copy
    (evaluate()'s staging of points, normals and footprints into pinned buffers) go
    through a pool of their own (not the CPU-launch pool, whose threads may be the callers).
    """
    global _copy_pool
    n = src.shape[0]
    parts = min(8, cpu_threads(), max(1, src.nbytes // COPY_SPLIT_BYTES))
    if parts <= 1 or n < parts:
        dst[...] = src
        return
    with _init_lock:
        if _copy_pool is None:
            _copy_pool = ThreadPoolExecutor(
                min(8, cpu_threads()), thread_name_prefix="gabortex-copy"
            )
    step = -(-n // parts)

    def part(start: int) -> None:
        dst[start : start + step] = src[start : start + step]

    for f in [_copy_pool.submit(part, s) for s in range(0, n, step)]:
        f.result()


def resolve_device(device=None) -> str:
    """None means CUDA when present, else the CPU; otherwise a Warp device name."""
    init()
    if device is None:
        return "cuda:0" if wp.is_cuda_available() else "cpu"
    try:
        return str(wp.get_device(str(device)))
    except Exception as exc:  # Warp raises a bare RuntimeError for unknown devices
        raise ArgumentError("device", f"unknown or unavailable device {device!r}") from exc


def load_modules(modules: Sequence, device: str) -> None:
    """Compile/load each Warp module (a Python module, or a Warp module's name) for
    `device` once, before threads launch from it."""
    init()
    for module in modules:
        key = (module if isinstance(module, str) else module.__name__, device)
        if key in _loaded:
            continue
        with _init_lock:
            if key not in _loaded:
                wp.load_module(module, device=device)
                _loaded.add(key)


def launch_points(
    kernel,
    n: int,
    per_point: Sequence,
    shared: Sequence,
    outputs: Sequence,
    device: str,
    stream=None,
) -> None:
    """Launch `kernel` over n points: on CUDA once, on the CPU in chunks across cores.

    per_point : Warp arrays indexed by point (sliced per chunk); an array of length 1 is a
        placeholder for an absent input and travels unsliced.
    shared : arguments common to every point.
    outputs : per-point output arrays (sliced per chunk).
    stream : CUDA only: launch on this stream and return at once (the caller synchronises);
        None launches on the device's stream and waits for the kernel.
    """
    if n == 0:
        return
    if not device.startswith("cpu") or n <= CPU_CHUNK:
        wp.launch(
            kernel,
            dim=n,
            inputs=[*per_point, *shared],
            outputs=list(outputs),
            device=device,
            stream=stream if not device.startswith("cpu") else None,
        )
        if not device.startswith("cpu") and stream is None:
            wp.synchronize_device(device)
        return

    def run(start: int, stop: int) -> None:
        chunk = [a if a.shape[0] == 1 and n > 1 else a[start:stop] for a in per_point]
        wp.launch(
            kernel,
            dim=stop - start,
            inputs=[*chunk, *shared],
            outputs=[o[start:stop] for o in outputs],
            device=device,
        )

    _run_chunks(n, run)


def launch_split(kernel, n: int, args: Callable[[int, int], tuple], device: str) -> None:
    """As `launch_points`, for arguments slicing cannot reach (structs of per-point arrays):
    args(start, stop) returns the (inputs, outputs) of points start..stop."""
    if n == 0:
        return
    if not device.startswith("cpu") or n <= CPU_CHUNK:
        inputs, outputs = args(0, n)
        wp.launch(kernel, dim=n, inputs=inputs, outputs=outputs, device=device)
        if not device.startswith("cpu"):
            wp.synchronize_device(device)
        return

    def run(start: int, stop: int) -> None:
        inputs, outputs = args(start, stop)
        wp.launch(kernel, dim=stop - start, inputs=inputs, outputs=outputs, device=device)

    _run_chunks(n, run)


def _run_chunks(n: int, run: Callable[[int, int], None]) -> None:
    """run(start, stop) over n points in CPU chunks on the pool, waiting for every one
    (a chunk's exception propagates)."""
    size = max(256, min(CPU_CHUNK, -(-n // (4 * cpu_threads()))))
    futures = [_executor().submit(run, s, min(n, s + size)) for s in range(0, n, size)]
    for f in futures:
        f.result()


# structs of per-point arrays (`interaction.TextureContext`, `shading.PixelSums`, ...):
# device arguments that travel as one `wp.struct`, sliced per CPU chunk by these


def struct_fields(cls) -> dict:
    """{name: dtype} of `cls`, a `wp.struct` whose fields are all 1-D arrays."""
    return {name: var.type.dtype for name, var in cls.vars.items()}


def struct_arrays(cls, n: int, device: str, alloc=wp.empty):
    """A `cls` with n entries in every field, each allocated by `alloc` (wp.empty or
    wp.zeros) on `device`."""
    out = cls()
    for name, dtype in struct_fields(cls).items():
        setattr(out, name, alloc(n, dtype=dtype, device=device))
    return out


def struct_slice(cls, value, start: int, stop: int):
    """Entries start..stop of every field of `value`, a `cls` (views, no copies)."""
    part = cls()
    for name in cls.vars:
        setattr(part, name, getattr(value, name)[start:stop])
    return part


def struct_numpy(cls, value) -> dict:
    """Every field of `value`, a `cls`, copied to a numpy array, keyed by name."""
    return {name: getattr(value, name).numpy() for name in cls.vars}

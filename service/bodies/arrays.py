"""Numeric arrays from a body: shapes, finiteness and coordinate bounds checked, 422
naming the field."""

from __future__ import annotations

import os
import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from service.problems import Problem

# below this many bytes one thread takes the min and max: the pool's hand-off costs more
SPLIT_BYTES = 8 << 20
_pool: ThreadPoolExecutor | None = None
_pool_lock = threading.Lock()


def _threads() -> int:
    try:
        return max(1, min(8, len(os.sched_getaffinity(0))))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, min(8, os.cpu_count() or 1))


def min_max(arr: np.ndarray) -> tuple[float, float]:
    """(min, max) of every value of `arr` (NaN and inf reach them), a large contiguous
    array's in parts across threads: numpy releases the GIL in its reductions, and one
    thread reads a 137 MiB points body at a few GB/s, about 30 ms of a request whose
    evaluation on a GPU takes 50 (a pool of its own: its callers may be any thread)."""
    global _pool
    parts = min(_threads(), arr.nbytes // SPLIT_BYTES)
    if parts <= 1 or not arr.flags.c_contiguous:
        return float(arr.min()), float(arr.max())
    with _pool_lock:
        if _pool is None:
            _pool = ThreadPoolExecutor(_threads(), thread_name_prefix="gabortex-check")
    flat = arr.reshape(-1)
    step = -(-flat.size // parts)

    def part(start: int) -> tuple[float, float]:
        piece = flat[start : start + step]
        return float(piece.min()), float(piece.max())

    found = [f.result() for f in [_pool.submit(part, k) for k in range(0, flat.size, step)]]
    # NaN wins either way, as it does in numpy's own reduction
    lows, highs = np.array([lo for lo, _ in found]), np.array([hi for _, hi in found])
    return float(lows.min()), float(highs.max())


def as_array(value, field: str, dtype=np.float64) -> np.ndarray:
    """Nested lists (or an array) as a numeric array; ragged input is a 422."""
    try:
        arr = np.asarray(value, dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise Problem(422, f"{field}: not a rectangular numeric array", field=field) from exc
    return arr


def records_within(field: np.ndarray, bound: float) -> bool:
    """True when `field` is a field of a structured (N,) array (`points`' structured
    points body) whose records hold one float dtype throughout, and every value in them is
    finite and within +-bound: then one contiguous min and max over the records stand for
    every field's value test (on strided fields numpy's reductions are several times
    slower). False says nothing: the fields are then tested one by one."""
    return records_pass(field.base, bound)


def records_pass(rec, bound: float) -> bool:
    """True when `rec` is a structured (N,) array whose records hold one float dtype
    throughout and every value in them is finite and within +-bound (one contiguous min
    and max); False says nothing (`records_within`). What a part of a body's records is
    tested with: a field's base is the whole body's."""
    if not isinstance(rec, np.ndarray) or rec.dtype.names is None or rec.ndim != 1:
        return False
    if not rec.flags.c_contiguous or not rec.size:
        return False
    parts = [rec.dtype.fields[k] for k in rec.dtype.names]
    base = parts[0][0].base
    if base.kind != "f" or rec.dtype.itemsize % base.itemsize:
        return False
    if any(d.base != base or offset % base.itemsize for d, offset, *_ in parts):
        return False
    flat = rec.view(base)  # every value of every record, the gaps' bytes included
    lo, hi = min_max(flat)
    return bool(np.isfinite(lo) and np.isfinite(hi) and max(hi, -lo) <= bound)


def check_array(
    arr: np.ndarray,
    field: str,
    tail: tuple[int, ...],
    n: int | None,
    bound: float | None = None,
    values: bool = True,
) -> None:
    """Shape (n, *tail), finite values within +-bound (when given), else 422 naming `field`.

    Coordinates are bounded by the range renders use (`schemas.MAX_COORDINATE`): beyond it
    float32 kernels overflow (1e39 is finite in float64, not in float32). values False
    checks the shape only (the values were tested already: `records_within`).
    """
    if arr.ndim != 1 + len(tail) or arr.shape[1:] != tail:
        want = "(N, " + ", ".join(map(str, tail)) + ")"
        raise Problem(422, f"{field}: expected shape {want}, got {arr.shape}", field=field)
    if n is not None and arr.shape[0] != n:
        raise Problem(
            422, f"{field}: expected {n} rows to match points, got {arr.shape[0]}", field=field
        )
    if not arr.size or not values:
        return
    # min and max: NaN and inf reach them, and neither makes an array-sized temporary
    lo, hi = min_max(arr)
    if arr.dtype.kind == "f" and not (np.isfinite(lo) and np.isfinite(hi)):
        raise Problem(422, f"{field}: contains NaN or infinite values", field=field)
    if bound is not None and max(hi, -lo) > bound:
        raise Problem(422, f"{field}: values must be within +-{bound:g}", field=field)


def npy_problem(field: str) -> Problem:
    """The 422 of bytes that are no .npy array, in our words: numpy's own text can hold
    reprs of its parser's internals (`<ast.Call object at 0x...>`)."""
    return Problem(
        422,
        f"{field}: not a readable .npy array (a .npy file is the magic \\x93NUMPY, a "
        "version, a header {'descr', 'fortran_order', 'shape'} and the data)",
        field=field,
    )


def read_npy(file, field: str) -> np.ndarray:
    """A numeric array from an .npy stream (no pickles, no object arrays)."""
    try:
        arr = np.load(file, allow_pickle=False)
    except Exception as exc:
        raise npy_problem(field) from exc
    if not isinstance(arr, np.ndarray) or arr.dtype.kind not in "fiu":
        raise Problem(422, f"{field}: expected a numeric .npy array", field=field)
    return arr

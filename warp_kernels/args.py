"""Argument checks shared by every noise, the baker and the octave sums, and seed folding.

One place for them because the service answers an `ArgumentError` as an RFC 9457 problem
naming its `field`: every check here raises one, its message "<field>: <detail>", and a
message, once published, stays word for word as it is.

Kernels take 32-bit seeds while users give unsigned 64-bit ones; `fold_seed` is the one
mapping between the two (every bit of the 64 changes the folded seed), so that a noise and
its octaves agree on what a seed means.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

# The evaluation modes every noise offers (a noise's kernels may number them: MODES[i]).
MODES = ("planar", "solid", "surface")
MAX_OCTAVES = 16
# seeds are unsigned 64-bit words: the fold keeps every bit of those and would drop the
# rest (a negative or wider int would alias an in-range seed), so those are refused
SEED_MAX = (1 << 64) - 1
# Each octave's frequency over the last one's, (low, high]; each amplitude likewise.
LACUNARITY_RANGE = (1.0, 16.0)
GAIN_RANGE = (0.0, 1.0)
# Every noise's base frequency, (low, high].
FREQUENCY_RANGE = (0.0, 1.0e6)
# The Gabor noise's parameter ranges, (low, high]: what its constructor accepts, and what
# the service's request schema states.
GABOR_RANGES = {
    "frequency": FREQUENCY_RANGE,
    "bandwidth": (0.0, 8.0),
    "impulses": (0.0, 1024.0),
    "angle": (0.0, math.pi),
    "truncation": (0.0, 0.999),
    "band": (0.0, 8.0),
}


class ArgumentError(ValueError):
    """An argument outside its domain: the caller's fault, never the code's.

    `field` names the argument (dotted where it is nested: `camera.fov_deg`), so that a
    caller can point at its own input without reading the message; the message reads
    "<field>: <detail>" (just the detail when no one field is to blame). A `ValueError`, so
    that code written against the plain type still catches it.
    """

    def __init__(self, field: str | None, detail: str):
        super().__init__(f"{field}: {detail}" if field else detail)
        self.field = field
        self.detail = detail


def as_float(name: str, value) -> float:
    """`value` as a Python float, or "<name>: must be a number"."""
    try:
        return float(value)
    except (TypeError, ValueError) as exc:
        raise ArgumentError(name, f"must be a number, got {value!r}") from exc


def check_float(name: str, value, minimum: float = 0.0, maximum: float = math.inf) -> float:
    """A finite number in the half-open interval (minimum, maximum]."""
    v = as_float(name, value)
    if not math.isfinite(v) or v <= minimum or v > maximum:
        raise ArgumentError(name, f"must be finite and in ({minimum}, {maximum}], got {value!r}")
    return v


def check_int(name: str, value, lo: int | None = None, hi: int | None = None) -> int:
    """An integer (Python or numpy, not bool), in [lo, hi] when both are given."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ArgumentError(name, f"must be an integer, got {value!r}")
    if lo is not None and hi is not None and not lo <= int(value) <= hi:
        raise ArgumentError(name, f"must be in [{lo}, {hi}], got {value!r}")
    return int(value)


def check_choice(name: str, value, choices: Sequence[str]) -> str:
    """One of `choices` (compared as given: no case folding)."""
    if value not in choices:
        raise ArgumentError(name, f"must be one of {', '.join(choices)}, got {value!r}")
    return value


def check_mode(mode) -> str:
    """A noise evaluation mode: one of MODES."""
    return check_choice("mode", mode, MODES)


def check_seed(seed) -> int:
    """A Python or numpy integer in [0, 2^64 - 1]; `fold_seed` makes it a kernel seed."""
    return check_int("seed", seed, 0, SEED_MAX)


def fold_seed(seed: int) -> int:
    """Any Python int to a signed 32-bit kernel seed (the high bits are mixed in)."""
    folded = fold_seed_u32(seed)
    return folded - (1 << 32) if folded >= (1 << 31) else folded


def fold_seed_u32(seed: int) -> int:
    """The same folding as `fold_seed`, as the unsigned 32-bit word (for uint32 hashes)."""
    seed = int(seed)
    return (seed ^ (seed >> 32)) & 0xFFFFFFFF


def check_octaves(octaves, lacunarity, gain) -> tuple[int, float, float]:
    """A fractal sum's shape: octaves in [1, MAX_OCTAVES], lacunarity in (1, 16], gain in (0, 1]."""
    n = check_int("octaves", octaves, 1, MAX_OCTAVES)
    lac = check_float("lacunarity", lacunarity, *LACUNARITY_RANGE)
    g = check_float("gain", gain, *GAIN_RANGE)
    return n, lac, g


def check_array(
    name: str,
    value,
    shape_tail: tuple[int, ...],
    n: int | None,
    dtype=np.float64,
    values: bool = True,
) -> np.ndarray:
    """A finite numeric array of shape (N, *shape_tail), N = n when n is given, as `dtype`.

    No copy when `value` already is such an array; with float32 the finiteness test is on
    the converted values, so numbers past float32's range count as infinite. values=False
    checks the shape only: for callers that test the values on the device (one pass there
    instead of one more over host memory), with the messages of `VALUE_ERRORS`.
    """
    try:
        with np.errstate(over="ignore"):  # past the dtype's range: inf, rejected below
            arr = np.asarray(value, dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise ArgumentError(name, "not a numeric array") from exc
    if arr.ndim != 1 + len(shape_tail) or arr.shape[1:] != shape_tail:
        want = "(N, " + ", ".join(str(s) for s in shape_tail) + ")"
        raise ArgumentError(name, f"expected shape {want}, got {arr.shape}")
    if n is not None and arr.shape[0] != n:
        raise ArgumentError(name, f"expected {n} rows to match points, got {arr.shape[0]}")
    if values and not np.all(np.isfinite(arr)):
        raise ArgumentError(name, "contains NaN or infinite values")
    return arr


def check_vec3(name: str, value) -> np.ndarray:
    """3 finite numbers (a position, a direction, a colour) as float64 (3,)."""
    try:
        v = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ArgumentError(name, f"must be 3 numbers, got {value!r}") from exc
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ArgumentError(name, f"must be 3 finite numbers, got {value!r}")
    return v


def check_direction(name: str, value) -> np.ndarray:
    """3 finite numbers, not all zero, as a unit vector (float64 (3,))."""
    d = check_array(name, [value], (3,), 1)[0]
    length = np.linalg.norm(d)
    if length < 1e-12:
        raise ArgumentError(name, "must be a non-zero vector")
    return d / length


def check_rows(name: str, value, tail: int, dtype=np.float64) -> np.ndarray:
    """An (N, tail) array of `dtype`; float arrays must be finite (mesh and film inputs)."""
    try:
        arr = np.asarray(value, dtype=dtype)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ArgumentError(name, "not a numeric array") from exc
    if arr.ndim != 2 or arr.shape[1] != tail:
        raise ArgumentError(name, f"expected shape (N, {tail}), got {arr.shape}")
    if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
        raise ArgumentError(name, "contains NaN or infinite values")
    return arr


# What `check_inputs` says about bad values, in the order it tests them: a device-side test
# that sets one flag per entry raises the first flagged one and so says what the host says.
VALUE_ERRORS = (
    "points: contains NaN or infinite values",
    "normals: contains NaN or infinite values",
    "normals: contains zero-length normals",
    "footprint: contains NaN or infinite values",
)


def value_error(index: int) -> ArgumentError:
    """The `ArgumentError` of `VALUE_ERRORS[index]` (a device-side test's flag)."""
    field, _, detail = VALUE_ERRORS[index].partition(": ")
    return ArgumentError(field, detail)


# below this length a surface normal has no direction (its float32 length, as in the kernels)
MIN_NORMAL_LENGTH = 1e-12


def check_inputs(
    points, normals, footprint, mode: str, dtype=np.float64, values: bool = True, normals_dtype=None
):
    """Validate a noise's `evaluate` inputs in the mode's own dimension d (2 planar, else 3).

    values=False checks shapes and converts only (no finiteness or normal-length test, no
    lengths returned): the caller tests the values on the device (`VALUE_ERRORS`).
    normals_dtype : the normals' dtype when it differs from `dtype` (None: `dtype`).

    Returns (as `dtype`; float32 inputs are not copied for float32)
    -------
    points : (N, d)
    normals : (N, 3) in surface mode (non-zero, not normalised), else None
    lengths : (N,), the normals' lengths in surface mode, else None
    footprint : (N, d, 2), or None
    """
    check_mode(mode)
    dim = 2 if mode == "planar" else 3
    pts = check_array("points", points, (dim,), None, dtype, values)
    n = pts.shape[0]
    nrm = lengths = None
    if mode == "surface":
        if normals is None:
            raise ArgumentError("normals", "required in surface mode")
        nrm = check_array("normals", normals, (3,), n, normals_dtype or dtype, values)
        if values:
            lengths = np.linalg.norm(nrm, axis=1)
            if np.any(lengths < MIN_NORMAL_LENGTH):
                raise value_error(2)
    elif normals is not None:  # not uploaded, so tested here in every case
        check_array("normals", normals, (3,), n, dtype)
    fp = None
    if footprint is not None:
        fp = check_array("footprint", footprint, (dim, 2), n, dtype, values)
    return pts, nrm, lengths, fp

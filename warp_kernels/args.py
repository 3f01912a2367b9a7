"""Argument checks shared by every noise, the baker and the octave sums, and seed folding.

One place for them because the service turns a `ValueError` whose message starts with
"<field>: " into an RFC 9457 problem naming that field: every check here raises exactly
that form, and a message, once published, stays word for word as it is.

Kernels take 32-bit seeds while users may give any Python int; `fold_seed` is the one
mapping between the two, so that a noise and its octaves agree on what a seed means.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

# The evaluation modes every noise offers (a noise's kernels may number them: MODES[i]).
MODES = ("planar", "solid", "surface")
MAX_OCTAVES = 16


def as_float(name: str, value) -> float:
    """`value` as a Python float, or "<name>: must be a number"."""
    try:
        return float(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: must be a number, got {value!r}") from exc


def check_float(name: str, value, minimum: float = 0.0, maximum: float = math.inf) -> float:
    """A finite number in the half-open interval (minimum, maximum]."""
    v = as_float(name, value)
    if not math.isfinite(v) or v <= minimum or v > maximum:
        raise ValueError(f"{name}: must be finite and in ({minimum}, {maximum}], got {value!r}")
    return v


def check_int(name: str, value, lo: int | None = None, hi: int | None = None) -> int:
    """An integer (Python or numpy, not bool), in [lo, hi] when both are given."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name}: must be an integer, got {value!r}")
    if lo is not None and hi is not None and not lo <= int(value) <= hi:
        raise ValueError(f"{name}: must be in [{lo}, {hi}], got {value!r}")
    return int(value)


def check_choice(name: str, value, choices: Sequence[str]) -> str:
    """One of `choices` (compared as given: no case folding)."""
    if value not in choices:
        raise ValueError(f"{name}: must be one of {', '.join(choices)}, got {value!r}")
    return value


def check_mode(mode) -> str:
    """A noise evaluation mode: one of MODES."""
    return check_choice("mode", mode, MODES)


def check_seed(seed) -> int:
    """Any Python or numpy integer; `fold_seed` makes it a kernel seed."""
    return check_int("seed", seed)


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
    lac = check_float("lacunarity", lacunarity, 1.0, 16.0)
    g = check_float("gain", gain, 0.0, 1.0)
    return n, lac, g


def check_array(name: str, value, shape_tail: tuple[int, ...], n: int | None) -> np.ndarray:
    """A finite numeric array of shape (N, *shape_tail), N = n when n is given: float64."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: not a numeric array") from exc
    if arr.ndim != 1 + len(shape_tail) or arr.shape[1:] != shape_tail:
        want = "(N, " + ", ".join(str(s) for s in shape_tail) + ")"
        raise ValueError(f"{name}: expected shape {want}, got {arr.shape}")
    if n is not None and arr.shape[0] != n:
        raise ValueError(f"{name}: expected {n} rows to match points, got {arr.shape[0]}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: contains NaN or infinite values")
    return arr


def check_rows(name: str, value, tail: int, dtype=np.float64) -> np.ndarray:
    """An (N, tail) array of `dtype`; float arrays must be finite (mesh and film inputs)."""
    try:
        arr = np.asarray(value, dtype=dtype)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ValueError(f"{name}: not a numeric array") from exc
    if arr.ndim != 2 or arr.shape[1] != tail:
        raise ValueError(f"{name}: expected shape (N, {tail}), got {arr.shape}")
    if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: contains NaN or infinite values")
    return arr


def check_inputs(points, normals, footprint, mode: str):
    """Validate a noise's `evaluate` inputs in the mode's own dimension d (2 planar, else 3).

    Returns
    -------
    points : (N, d) float64
    normals : (N, 3) float64 in surface mode (non-zero, not normalised), else None
    lengths : (N,) float64, the normals' lengths in surface mode, else None
    footprint : (N, d, 2) float64, or None
    """
    check_mode(mode)
    dim = 2 if mode == "planar" else 3
    pts = check_array("points", points, (dim,), None)
    n = pts.shape[0]
    nrm = lengths = None
    if mode == "surface":
        if normals is None:
            raise ValueError("normals: required in surface mode")
        nrm = check_array("normals", normals, (3,), n)
        lengths = np.linalg.norm(nrm, axis=1)
        if np.any(lengths < 1e-12):
            raise ValueError("normals: contains zero-length normals")
    elif normals is not None:
        check_array("normals", normals, (3,), n)
    fp = None
    if footprint is not None:
        fp = check_array("footprint", footprint, (dim, 2), n)
    return pts, nrm, lengths, fp

"""Periods: noise that repeats exactly along some axes of noise space (tileable textures).

Every noise type takes `period` the same way (`check_period`), and evaluates its points
reduced into the first period in float64 (`wrap_points`): then each tile repeats the first
to one float32 rounding, not to the rounding of a large coordinate. Lattice noises also
need whole cells in a period (`lattice_cells`).
"""

from __future__ import annotations

import numpy as np

from .args import ArgumentError


def check_period(period) -> np.ndarray | None:
    """None, or per-axis periods (3,): one number repeats every axis alike; two leave z
    free (0: that axis does not repeat)."""
    if period is None:
        return None
    try:
        values = np.atleast_1d(np.asarray(period, dtype=np.float64))
    except (TypeError, ValueError) as exc:
        raise ArgumentError("period", f"must be a number or 2-3 numbers, got {period!r}") from exc
    if values.ndim != 1 or len(values) not in (1, 2, 3):
        raise ArgumentError("period", f"must be a number or 2-3 numbers, got {period!r}")
    if len(values) == 3 and values[2] == 0 and np.all(np.isfinite(values)):
        if np.all(values[:2] > 0):
            return values  # (px, py, 0): what this function makes of two numbers
    if not np.all(np.isfinite(values)) or np.any(values <= 0):
        raise ArgumentError("period", f"must be finite and positive, got {period!r}")
    if len(values) == 1:
        return np.repeat(values, 3)
    return np.concatenate([values, np.zeros(3 - len(values))])


def wrap_points(points: np.ndarray, period: np.ndarray | None) -> np.ndarray:
    """(N, d) points reduced into [0, period) along each repeating axis, in float64."""
    if period is None:
        return points
    per = period[: points.shape[1]]
    p64 = np.asarray(points, dtype=np.float64)
    return np.where(per > 0, np.mod(p64, np.where(per > 0, per, 1.0)), p64)


def lattice_cells(period: np.ndarray, frequency: float) -> np.ndarray:
    """(3,) int: whole lattice cells per period along each repeating axis (0 where free),
    the nearest count to period x frequency and at least 1. The lattice is stretched along
    that axis to fit them (cells / period per unit instead of `frequency`): by at most
    half a cell over the period."""
    cells = np.where(period > 0, np.maximum(1, np.rint(period * frequency)), 0)
    return cells.astype(np.int64)


def check_whole_lacunarity(lacunarity: float, octaves: int) -> None:
    """Octave k of a periodic lattice noise has cells x lacunarity^k cells a period: a whole
    number only for a whole-number lacunarity (Gabor noise's impulses repeat at any)."""
    if octaves > 1 and lacunarity != round(lacunarity):
        raise ArgumentError(
            "lacunarity",
            f"a periodic lattice noise needs a whole-number lacunarity (every octave must "
            f"repeat with the period), got {lacunarity:g}",
        )

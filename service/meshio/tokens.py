"""Text of numbers, line by line, read over the bytes with numpy: no Python object per
token or per line (a `str.split()` of a file of one-digit lines costs about 50 times its
size; this costs 8 bytes per number and 4 per line), in blocks of `BLOCK` bytes so that
the masks and positions of one block are all that is held besides the result."""

from __future__ import annotations

import re
import warnings

import numpy as np

from service.meshio.clock import checkpoint
from service.meshio.errors import MeshError

BLOCK = 1 << 18  # bytes per block (cut at a line end)
COMMENT = re.compile(rb"#[^\n]*")


def strip_comments(data) -> bytes:
    """`data` without `#` comments (to the end of their line); one copy, only when any."""
    data = bytes(data)
    return COMMENT.sub(b"", data) if b"#" in data else data


def numbers_by_line(data, what: str, max_lines: int | None = None):
    """(values (N,) float64, tokens per line (L,) int32) of the non-empty lines of `data`,
    every token a number (else `MeshError` naming `what`). max_lines : stop once that
    many non-empty lines are read (the rest of the file is not looked at)."""
    view = memoryview(data).cast("B")
    values, counts = [], []
    lines = 0
    for _, block in line_blocks(view):
        if max_lines is not None and lines >= max_lines:
            break
        checkpoint()
        v, c = block_numbers(block, what)
        values.append(v)
        counts.append(c)
        lines += len(c)
    if not counts:
        return np.zeros(0), np.zeros(0, np.int32)
    v = values[0] if len(values) == 1 else np.concatenate(values)
    c = counts[0] if len(counts) == 1 else np.concatenate(counts)
    if max_lines is not None and len(c) > max_lines:
        v, c = v[: int(c[:max_lines].sum())], c[:max_lines]
    return v, c


def line_blocks(view):
    """(offset, slice) of `view` in blocks of about BLOCK bytes, each cut after a line end
    (a longer line is looked for further on, a window at a time)."""
    at = 0
    while at < len(view):
        end = min(len(view), at + BLOCK)
        if end < len(view):
            nl = bytes(view[end - 1 : end + 65536]).find(b"\n")
            while nl < 0 and end < len(view):
                end = min(len(view), end + 65536)
                nl = bytes(view[end - 1 : end + 65536]).find(b"\n")
            end = len(view) if nl < 0 else end + nl
        yield at, view[at:end]
        at = end


def block_numbers(block, what: str):
    """(values, tokens per non-empty line) of one block (`numbers_by_line`'s step)."""
    b = np.frombuffer(block, dtype=np.uint8)
    space = b <= 32  # the separators of such text: spaces, tabs, CR, LF
    start = ~space
    start[1:] &= space[:-1]
    tokens = np.flatnonzero(start)
    del start, space
    ends = np.flatnonzero(b == 10)
    line = np.searchsorted(ends, tokens)  # the line of each token
    per_line = np.bincount(line, minlength=len(ends) + 1).astype(np.int32)
    per_line = per_line[per_line > 0]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # text that is not a number: an error, not a stop
        try:
            values = np.fromstring(bytes(block), dtype=np.float64, sep=" ")
        except (ValueError, DeprecationWarning) as exc:
            raise MeshError(f"{what}: a line holds something other than numbers") from exc
    if len(values) != len(tokens):
        raise MeshError(f"{what}: a line holds something other than numbers")
    return values, per_line


STEP = 1 << 18  # values per step of `integers` and `list_items` (their temporaries)


def integers(values: np.ndarray, what: str) -> np.ndarray:
    """`values` as int64, each a whole number within +-2^53 (else `MeshError`), STEP
    values at a time."""
    out = np.empty(len(values), dtype=np.int64)
    for a in range(0, len(values), STEP):
        v = values[a : a + STEP]
        if not (v.min() > -(2.0**53) and v.max() < 2.0**53):
            raise MeshError(f"{what}: an index or count is not a whole number")
        out[a : a + STEP] = v
        if not np.array_equal(out[a : a + STEP], v):
            raise MeshError(f"{what}: an index or count is not a whole number")
    return out


def line_starts(counts: np.ndarray) -> np.ndarray:
    """(L,) int64 index of each line's first value."""
    starts = np.zeros(len(counts), dtype=np.int64)
    np.cumsum(counts[:-1], out=starts[1:])
    return starts


def list_sizes(values, starts, before: int, what: str) -> np.ndarray:
    """(L,) int64 list lengths of lines [before scalars][n][n items]...: each line's
    value at `before` (a whole number, at least 0)."""
    sizes = integers(values[starts + before], what)
    if len(sizes) and sizes.min() < 0:
        raise MeshError(f"{what}: a negative list length")
    return sizes


def list_items(values, counts, starts, sizes, before: int, after: int | None, what: str):
    """(sum sizes,) integer items (int32 where they fit, else int64) of lines [before
    scalars][n][n items][after scalars]; after None: any number of values may follow the
    items (OFF's face colours)."""
    need = before + 1 + sizes
    if after is None and len(need) and np.any(counts < need):
        raise MeshError(f"{what}: a line holds fewer numbers than its list length says")
    if after is not None and not np.array_equal(counts, need + after):
        raise MeshError(f"{what}: a line's list length does not match its numbers")
    total = int(sizes.sum())
    ends = np.cumsum(sizes)
    items = np.empty(total, dtype=np.int32 if total < 2**31 else np.int64)
    wide = False
    line = 0
    while line < len(sizes):  # lines holding about STEP items at a time
        stop = max(line + 1, int(np.searchsorted(ends, ends[line] - sizes[line] + STEP)))
        n, e = sizes[line:stop], ends[line:stop]
        first = int(e[0] - n[0])  # the step's first item
        at = np.repeat(starts[line:stop] + before + 1 - (e - n - first), n)
        at += np.arange(len(at))  # each item's value: its line's first item, then in turn
        part = integers(values[at], what)
        if not wide and len(part) and np.abs(part).max() >= 2**31:
            items, wide = items.astype(np.int64), True
        items[first : first + len(part)] = part
        line = stop
    return items

"""PNG bytes in memory through imagecodecs (libpng and zlib), with fast deflate settings.

OpenImageIO's Python API writes files only, so a PNG through it costs a temporary file,
its write and its read back on top of the compression. imagecodecs encodes from the array
to bytes directly. The settings are those a render is served with: zlib level 1 and the
'sub' row filter (libpng's adaptive filter choice and level 6 take several times longer
for ~10% fewer bytes on a 1024 x 1024 render; benchmarks/NOTES.md has the figures).
"""

from __future__ import annotations

import imagecodecs
import numpy as np

# zlib level 1: fastest deflate that still finds matches
PNG_LEVEL = 1
PNG_FILTER = imagecodecs.PNG.FILTER.SUB


def png_bytes(data: np.ndarray) -> bytes:
    """PNG file bytes of an image.

    data : (H, W, C) uint8 or uint16, C in 1..4 (grey, grey + alpha, RGB, RGBA)
    """
    if data.dtype not in (np.uint8, np.uint16) or data.ndim != 3 or not 1 <= data.shape[2] <= 4:
        raise ValueError(f"png: needs (H, W, 1..4) uint8 or uint16, got {data.shape} {data.dtype}")
    pixels = np.ascontiguousarray(data[:, :, 0] if data.shape[2] == 1 else data)
    return bytes(imagecodecs.png_encode(pixels, level=PNG_LEVEL, filter=PNG_FILTER))

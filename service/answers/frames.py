"""A texture's animation as an answer: a zip of frames, a flipbook atlas, or an animated
WebP / APNG preview (Pillow), each frame's pixels as a still texture's
(`encoding.texture_pixels`)."""

from __future__ import annotations

import io
import json

import numpy as np

from service.answers import encoding
from service.work.frames import flipbook, flipbook_layout

PREVIEW_TYPES = {"webp": "image/webp", "apng": "image/apng"}
# the shortest frame previews keep (browsers play faster frames at 10 fps)
MIN_FRAME_MS = 20


def animation_bytes(frames: list[np.ndarray], noise, req, times: list[float], **how):
    """(body, media type, headers) of `req.animation` for the frames' values (H, W[, k]),
    frame f at times[f]."""
    fmt = req.format
    if req.animation == "zip":
        ext = "png" if fmt == "png" else fmt
        files = {
            f"texture.f{f:04d}.{ext}": encoding.texture_bytes(v, noise, fmt, **how)
            for f, v in enumerate(frames)
        }
        about = {
            "frames": [
                {"frame": f, "time": t, "file": name}
                for f, (t, name) in enumerate(zip(times, files, strict=True))
            ],
            "loop": req.noise.loop,
            "shutter": req.noise.shutter,
            "width": req.width,
            "height": req.height,
        }
        files["texture.json"] = json.dumps(about, indent=1).encode()
        return encoding.zip_bytes(files), encoding.ZIP, {}
    if req.animation == "flipbook":
        rows, columns = flipbook_layout(len(frames))
        atlas = flipbook(frames, rows, columns)
        headers = {
            "Flipbook-Rows": str(rows),
            "Flipbook-Columns": str(columns),
            "Flipbook-Frames": str(len(frames)),
        }
        body = encoding.texture_bytes(atlas, noise, fmt, **how)
        return body, encoding.IMAGE_TYPES[fmt], headers
    return preview_bytes(frames, noise, req, **how), PREVIEW_TYPES[req.animation], {}


def preview_bytes(frames: list[np.ndarray], noise, req, **how) -> bytes:
    """An animated, looping, lossless 8-bit WebP or APNG: grey frames of a scalar output,
    RGB of a normal map; the loop lasts noise.loop seconds."""
    from PIL import Image

    images = []
    for v in frames:
        pixels, _ = encoding.texture_pixels(v, noise, "png", **how)
        pixels = np.asarray(pixels, dtype=np.uint8)
        images.append(Image.fromarray(pixels[:, :, 0] if pixels.shape[2] == 1 else pixels))
    duration = max(MIN_FRAME_MS, round(1000.0 * req.noise.loop / len(frames)))
    buf = io.BytesIO()
    kind = {"webp": "WEBP", "apng": "PNG"}[req.animation]
    extra = {"lossless": True} if kind == "WEBP" else {}
    images[0].save(
        buf,
        kind,
        save_all=True,
        append_images=images[1:],
        duration=duration,
        loop=0,
        **extra,
    )
    return buf.getvalue()

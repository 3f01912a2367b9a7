"""service/png.py: PNG bytes from imagecodecs decode (with OpenImageIO, another decoder) to
exactly the pixels encoded, for every channel count and both bit depths the service writes,
and `encoding.encode` sends 8/16-bit PNGs through it."""

from __future__ import annotations

import numpy as np
import pytest
from svc_helpers import decode_image

from service.answers import encoding
from service.answers.png import png_bytes


def pixels(h, w, c, dtype, seed=0):
    """Noise over a gradient: both the literal and the matched paths of deflate."""
    rng = np.random.default_rng(seed)
    top = np.iinfo(dtype).max
    ramp = np.linspace(0, top, w)[None, :, None] * np.ones((h, 1, c))
    noisy = ramp + rng.normal(0, top / 20, (h, w, c))
    return np.clip(noisy, 0, top).astype(dtype)


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
@pytest.mark.parametrize("channels, names", [(1, ["Y"]), (3, ["R", "G", "B"])])
def test_png_decodes_to_the_same_pixels(dtype, channels, names):
    image = pixels(67, 131, channels, dtype)
    data = png_bytes(image)
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    back, got_names = decode_image(data, "png")
    assert back.dtype == dtype
    np.testing.assert_array_equal(back.reshape(image.shape), image)
    if names:
        assert got_names == names


def test_rgba_png_keeps_its_unassociated_alpha():
    """Pillow reads PNG alpha as stored (OpenImageIO would premultiply it on reading)."""
    import io

    from PIL import Image

    image = pixels(40, 50, 4, np.uint8, seed=3)
    back = np.asarray(Image.open(io.BytesIO(png_bytes(image))).convert("RGBA"))
    np.testing.assert_array_equal(back, image)


def test_encode_sends_integer_pngs_through_it_and_compresses():
    image = pixels(256, 256, 3, np.uint8)
    data = encoding.encode(image, "png", attributes=encoding.FAST_PNG)
    assert data == png_bytes(image)
    back, _ = decode_image(data, "png")
    np.testing.assert_array_equal(back, image)
    # deflate did something: a smooth ramp (the noisy image's size depends on the zlib
    # build and level; a ramp's does not come near its raw size with any of them)
    ramp = np.broadcast_to(np.arange(256, dtype=np.uint8)[None, :, None], (256, 256, 3))
    smooth = encoding.encode(np.ascontiguousarray(ramp), "png", attributes=encoding.FAST_PNG)
    assert len(smooth) < ramp.nbytes / 4


@pytest.mark.parametrize(
    "bad",
    [np.zeros((4, 4, 3), np.float32), np.zeros((4, 4), np.uint8), np.zeros((4, 4, 5), np.uint8)],
)
def test_png_refuses_what_it_cannot_write(bad):
    with pytest.raises(ValueError, match="^png: needs"):
        png_bytes(bad)

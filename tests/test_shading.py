"""Shading on the device against its numpy twins: the resolve of the pixel sums, 8-bit
quantisation (the service's `encoding.quantize`), and renders that copy back only what is
read."""

import numpy as np
import trimesh
import warp as wp

from service.answers import encoding
from warp_kernels import GaborNoise, render, shading
from warp_kernels.camera import frame_mesh

DEV = "cpu"


def random_sums(n=20000, seed=0):
    rng = np.random.default_rng(seed)
    hits = rng.integers(0, 4, n).astype(np.float32)
    normal = rng.normal(size=(n, 3)).astype(np.float32) * (hits > 0)[:, None]
    normal[:5] = 0.0  # hits whose normals cancel
    hits[:5] = 2.0
    return {
        "color": rng.uniform(0, 1, (n, 3)).astype(np.float32),
        "value": (rng.normal(size=n) * hits).astype(np.float32),
        "depth": (rng.uniform(1, 9, n) * hits).astype(np.float32),
        "normal": normal,
        "hits": hits,
    }


def test_resolve_kernel_matches_its_numpy_twin():
    sums = random_sums()
    film = shading.PixelSums()
    for name, dtype in shading.SUM_FIELDS.items():
        setattr(film, name, wp.array(sums[name], dtype=dtype, device=DEV))
    got = {k: a.numpy() for k, a in shading.resolve(film, 3, DEV).items()}
    want = shading.resolve_reference(sums, 3)
    for name in ("value", "depth", "normal", "mask"):
        np.testing.assert_array_equal(got[name], want[name], err_msg=name)
    miss = sums["hits"] == 0
    assert miss.any() and np.all(np.isinf(got["depth"][miss])) and np.all(got["value"][miss] == 0)
    np.testing.assert_allclose(np.linalg.norm(got["normal"][~miss][5:], axis=1), 1.0, rtol=1e-6)
    assert np.all(got["normal"][:5] == 0)


def test_quantize8_is_the_services_quantize():
    rng = np.random.default_rng(1)
    c = rng.uniform(-0.2, 1.2, (30000, 3)).astype(np.float32)
    c[:256, 0] = (np.arange(256) + 0.5) / 255.0  # halfway cases round to even
    c[:256, 1] = np.arange(256) / 255.0
    c[256:260] = [[0.0, 1.0, -0.0], [np.inf, -np.inf, 1e30], [1.0, 0.5, 0.25], [-1e30, 2, 3]]
    got = shading.quantize8(wp.array(c, dtype=wp.vec3, device=DEV), DEV).numpy()
    want = encoding.quantize(c, 8)
    np.testing.assert_array_equal(got.reshape(-1, 3), want)
    assert len(np.unique(want[:256, 0])) > 128  # the halfway column spans the range


def test_render_copies_back_only_what_is_read():
    m = trimesh.creation.icosphere(2)
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    cam = frame_mesh(v, 48, 40)
    r = render.render(v, f, GaborNoise(frequency=3.0), cam, spp=2, device=DEV)
    rgb = r.rgb8()
    assert rgb.shape == (40, 48, 3) and rgb.dtype == np.uint8
    assert not r._host  # nothing copied to the host yet
    np.testing.assert_array_equal(rgb, encoding.quantize(r.color, 8))
    assert set(r._host) == {"color"}
    assert r.mask.shape == (40, 48) and 0.2 < (r.mask > 0).mean() < 0.9
    assert rgb[r.mask > 0].std() > 10

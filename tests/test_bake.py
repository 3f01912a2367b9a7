"""UV-space baking (CPU): texel points and footprints, noise values, seam padding, xatlas."""

import numpy as np
import pytest
import trimesh

from warp_kernels import GaborNoise, bake

DEV = "cpu"


@pytest.fixture(scope="module", autouse=True)
def _load():
    bake.load(DEV)


def quad(size=2.0):
    v = np.array([[0, 0, 0], [size, 0, 0], [size, size, 0], [0, size, 0]], dtype=float)
    f = np.array([[0, 1, 2], [0, 2, 3]])
    return v, f, v[:, :2] / size


def reference_texels(vertices, faces, uvs, normals, res, texels):
    """Slow numpy rasteriser: (points, normals, footprints) of the given covered texels."""
    y, x = np.divmod(texels, res)
    c = np.stack([(x + 0.5) / res, 1.0 - (y + 0.5) / res], 1)
    tri_uv = uvs[faces]  # (F, 3, 2)
    a, b, d = tri_uv[:, 0], tri_uv[:, 1], tri_uv[:, 2]
    points, nrms, fps = [], [], []
    for q in c:
        # barycentric of q in every triangle; keep the highest face index containing it
        m = np.stack([a - d, b - d], -1)  # (F, 2, 2)
        det = np.linalg.det(m)
        ok = np.abs(det) > 1e-14
        w = np.full((len(faces), 2), -1.0)
        w[ok] = np.linalg.solve(m[ok], (q - d[ok])[..., None])[..., 0]
        inside = ok & (w[:, 0] >= -1e-5) & (w[:, 1] >= -1e-5) & (w.sum(1) <= 1 + 1e-5)
        k = np.flatnonzero(inside).max()
        p0, p1, p2 = vertices[faces[k]]
        e = np.stack([p0 - p2, p1 - p2], -1)  # (3, 2)
        points.append(p2 + e @ w[k])
        bary = np.array([w[k, 0], w[k, 1], 1 - w[k].sum()])
        n = bary @ normals[faces[k]]
        nrms.append(n / np.linalg.norm(n))
        # [dP/du dP/dv] = E M^-1
        fps.append(0.5 / res * e @ np.linalg.inv(m[k]))
    return np.array(points), np.array(nrms), np.array(fps)


def test_quad_texels_are_the_noise_at_their_points_with_the_texel_footprint():
    v, f, uv = quad(2.0)
    noise = GaborNoise(frequency=5.0, seed=9)
    res = 32
    r = bake.bake(v, f, noise, res, uvs=uv, padding=0, device=DEV)
    assert r.texture.shape == (res, res) and r.texture.dtype == np.float32
    assert r.mask.all()  # the quad covers the whole uv square
    # row j holds v = 1 - (j + 0.5) / R; column i holds u = (i + 0.5) / R
    j, i = np.mgrid[0:res, 0:res]
    p = np.stack([2 * (i + 0.5) / res, 2 * (1 - (j + 0.5) / res), 0 * i], -1).reshape(-1, 3)
    np.testing.assert_allclose(r.points.reshape(-1, 3), p, atol=1e-5)
    # J = 0.5 [dP/du, dP/dv] / R = diag(1/R, 1/R)
    fp = np.zeros((res * res, 3, 2))
    fp[:, 0, 0] = fp[:, 1, 1] = 0.5 * 2.0 / res
    want = noise.evaluate(p, footprint=fp, mode="solid", device=DEV)
    np.testing.assert_allclose(r.texture.ravel(), want, atol=1e-5)
    assert np.abs(want).std() > 0.3 * np.sqrt(noise.variance("solid"))
    unf = bake.bake(v, f, noise, res, uvs=uv, padding=0, filtered=False, device=DEV)
    np.testing.assert_allclose(
        unf.texture.ravel(), noise.evaluate(p, mode="solid", device=DEV), atol=1e-5
    )


@pytest.mark.parametrize("mode", ["solid", "surface"])
def test_sphere_texels_match_a_numpy_rasteriser(mode):
    m = trimesh.creation.icosphere(subdivisions=2)
    v = np.asarray(m.vertices)
    noise = GaborNoise(frequency=6.0, seed=1)
    res = 48
    r = bake.bake(v, m.faces, noise, res, mode=mode, vertex_normals=v, padding=2, device=DEV)
    covered = np.flatnonzero(r.mask.ravel())
    assert 0.2 < r.mask.mean() < 0.95
    pick = np.random.default_rng(0).choice(covered, 60, replace=False)
    uv = r.uvs.astype(np.float64)
    pts, nrm, fps = reference_texels(r.vertices, r.faces, uv, r.vertex_normals, res, pick)
    np.testing.assert_allclose(r.points.reshape(-1, 3)[pick], pts, atol=1e-4)
    # points lie on the mesh, which is inscribed in the unit sphere
    assert np.all(np.linalg.norm(pts, axis=1) <= 1 + 1e-5)
    assert np.all(np.linalg.norm(pts, axis=1) > 0.9)
    if mode == "solid":
        want = noise.evaluate(pts, footprint=fps, mode="solid", device=DEV)
    else:
        want = noise.evaluate(pts, nrm, footprint=fps, mode="surface", device=DEV)
    np.testing.assert_allclose(r.texture.ravel()[pick], want, atol=1e-4)
    assert np.abs(want).max() > 0.5 * np.sqrt(noise.variance(mode))


def test_padding_fills_texels_next_to_charts_and_no_further():
    m = trimesh.creation.icosphere(subdivisions=2)
    v = np.asarray(m.vertices)
    noise = GaborNoise(frequency=6.0, seed=1)
    res, pad = 64, 3
    r = bake.bake(v, m.faces, noise, res, padding=pad, device=DEV)
    raw = bake.bake(r.vertices, r.faces, noise, res, uvs=r.uvs, padding=0, device=DEV)
    np.testing.assert_array_equal(raw.mask, r.mask)
    # Chebyshev distance to the nearest covered texel, by repeated 3x3 growth
    dist = np.where(r.mask, 0, 10**6)
    grown = r.mask.copy()
    for k in range(1, pad + 2):
        g = np.pad(grown, 1)
        nb = np.zeros_like(grown)
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                nb |= g[1 + dy : 1 + dy + res, 1 + dx : 1 + dx + res]
        dist[nb & ~grown] = k
        grown = nb
    np.testing.assert_array_equal(r.padded_mask, dist <= pad)
    assert (r.padded_mask & ~r.mask).sum() > 0
    # covered texels are untouched; padded ones stay within the range of their charts
    np.testing.assert_array_equal(r.texture[r.mask], raw.texture[r.mask])
    assert np.all(r.texture[~r.padded_mask] == 0)
    lo, hi = raw.texture[r.mask].min(), raw.texture[r.mask].max()
    ring = r.padded_mask & ~r.mask
    assert np.all((r.texture[ring] >= lo) & (r.texture[ring] <= hi))
    # one round grows the charts by exactly one texel
    one = bake.dilate(raw.texture, raw.mask, 1, DEV)
    np.testing.assert_array_equal(one[1], dist <= 1)


def test_bilinear_lookups_on_the_mesh_read_only_baked_texels():
    m = trimesh.creation.icosphere(subdivisions=2)
    r = bake.bake(m.vertices, m.faces, GaborNoise(frequency=6.0), 64, padding=2, device=DEV)
    rng = np.random.default_rng(3)
    face = rng.integers(0, len(r.faces), 4000)
    w = rng.dirichlet([1, 1, 1], 4000)
    uv = np.einsum("nk,nkd->nd", w, r.uvs[r.faces[face]])
    # the four taps of a bilinear lookup (texel centres at (i + 0.5) / R)
    x = uv[:, 0] * 64 - 0.5
    y = (1 - uv[:, 1]) * 64 - 0.5
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    for dx in (0, 1):
        for dy in (0, 1):
            xi, yi = np.clip(x0 + dx, 0, 63), np.clip(y0 + dy, 0, 63)
            assert r.padded_mask[yi, xi].all()
    # without padding some of them would read background
    miss = 0
    for dx in (0, 1):
        for dy in (0, 1):
            miss += (~r.mask[np.clip(y0 + dy, 0, 63), np.clip(x0 + dx, 0, 63)]).sum()
    assert miss > 0


def test_xatlas_unwraps_meshes_without_uvs():
    m = trimesh.creation.icosphere(subdivisions=2)
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    r = bake.bake(v, f, GaborNoise(), 32, device=DEV)
    assert r.uvs.shape == (len(r.vertices), 2)
    assert r.uvs.min() >= 0 and r.uvs.max() <= 1
    np.testing.assert_array_equal(r.vertices, v[r.vertex_map])
    assert len(r.faces) == len(f) and r.faces.max() < len(r.vertices)
    # the same surface: every face maps back to one input face, areas preserved
    tri = r.vertices[r.faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    np.testing.assert_allclose(area.sum(), m.area, rtol=1e-9)
    back = np.sort(r.vertex_map[r.faces], axis=1)
    np.testing.assert_array_equal(np.unique(back, axis=0), np.unique(np.sort(f, axis=1), axis=0))
    assert 0.2 < r.mask.mean() < 0.95


def test_an_xatlas_crash_is_an_error_not_a_dead_process(monkeypatch):
    v, f, _ = quad()
    monkeypatch.setattr(bake, "_XATLAS_CHILD", "import os, signal; os.kill(os.getpid(), 11)")
    with pytest.raises(ValueError, match="^mesh: xatlas crashed"):
        bake.bake(v, f, GaborNoise(), 8, device=DEV)
    monkeypatch.setattr(bake, "_XATLAS_CHILD", "import time; time.sleep(30)")
    with pytest.raises(TimeoutError):
        bake.bake(v, f, GaborNoise(), 8, device=DEV, unwrap_timeout=0.5)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"resolution": 0}, "resolution"),
        ({"padding": -1}, "padding"),
        ({"mode": "planar"}, "mode"),
        ({"uvs": np.zeros((2, 2))}, "uvs"),
    ],
)
def test_bad_bake_arguments_name_the_field(kwargs, field):
    v, f, _ = quad()
    with pytest.raises(ValueError, match=f"^{field}"):
        bake.bake(v, f, GaborNoise(), **{"resolution": 8, "device": DEV, **kwargs})


def test_an_unwrap_stops_when_its_checkpoint_raises():
    """xatlas runs in a child process that a cancelled bake must not wait for: the
    checkpoint's exception kills the child and reaches the caller within a poll or two."""
    import time

    import trimesh

    mesh = trimesh.creation.icosphere(5)  # seconds of xatlas work

    class Stop(Exception):
        pass

    calls = []

    def checkpoint():
        calls.append(time.perf_counter())
        if len(calls) >= 2:
            raise Stop()

    t0 = time.perf_counter()
    with pytest.raises(Stop):
        bake.unwrap(mesh.vertices, mesh.faces, 256, 2, checkpoint=checkpoint)
    assert len(calls) == 2
    assert calls[0] - t0 < 10 * bake.CHILD_POLL_S + 1.0  # polled while the child worked

"""Tangent frames from UVs (warp_kernels.tangents) and the bake's normal maps in them."""

import numpy as np
import pytest
import warp as wp

import warp_kernels
from warp_kernels import GaborNoise, bake, frame
from warp_kernels.tangents import bitangents, vertex_tangents


def _cuda() -> bool:
    import warp as wp

    warp_kernels._runtime.init()
    return wp.is_cuda_available()


DEVICES = ["cpu", pytest.param("cuda:0", marks=pytest.mark.skipif(not _cuda(), reason="no CUDA"))]


def plane(angle: float = 0.3, mirrored: bool = False):
    """A unit square in z = 0 whose UVs are rotated by `angle` (and mirrored in u)."""
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=float)
    f = np.array([[0, 1, 2], [0, 2, 3]])
    c, s = np.cos(angle), np.sin(angle)
    uv = 0.5 + 0.6 * (v[:, :2] - 0.5) @ np.array([[c, -s], [s, c]]).T
    if mirrored:
        uv[:, 0] = 1.0 - uv[:, 0]
    return v, f, uv, np.tile([0.0, 0.0, 1.0], (4, 1))


@pytest.mark.parametrize("mirrored", [False, True])
def test_plane_tangents_are_dp_du_and_the_handedness_follows_dp_dv(mirrored):
    v, f, uv, n = plane(0.3, mirrored)
    t = vertex_tangents(v, f, uv, n)
    # [dP/du dP/dv] = [edges in xy] [edges in uv]^-1 (the xy edges are the identity)
    inv = np.linalg.inv(np.column_stack([uv[1] - uv[0], uv[3] - uv[0]]))
    dpdu = np.array([inv[0, 0], inv[1, 0], 0.0])
    dpdv = np.array([inv[0, 1], inv[1, 1], 0.0])
    np.testing.assert_allclose(t[:, :3], np.tile(dpdu / np.linalg.norm(dpdu), (4, 1)), atol=1e-12)
    assert np.all(t[:, 3] == (-1.0 if mirrored else 1.0))
    b = bitangents(t, n)
    np.testing.assert_allclose(b, np.tile(dpdv / np.linalg.norm(dpdv), (4, 1)), atol=1e-12)


def latitude_band(rows: int = 8, cols: int = 24):
    """A sphere's band |latitude| < 60 deg with equirectangular UVs (a seam at u = 0, 1):
    vertices, counter-clockwise faces seen from outside, uvs, normals."""
    lat = np.linspace(-np.pi / 3, np.pi / 3, rows + 1)
    lon = np.linspace(0.0, 2.0 * np.pi, cols + 1)
    la, lo = np.meshgrid(lat, lon, indexing="ij")
    p = np.stack([np.cos(la) * np.cos(lo), np.cos(la) * np.sin(lo), np.sin(la)], -1)
    uv = np.stack([lo / (2 * np.pi), (la - lat[0]) / (lat[-1] - lat[0])], -1)
    k = np.arange((rows + 1) * (cols + 1)).reshape(rows + 1, cols + 1)
    a, b, c, d = k[:-1, :-1], k[:-1, 1:], k[1:, 1:], k[1:, :-1]
    f = np.concatenate([np.stack([a, b, c], -1), np.stack([a, c, d], -1)]).reshape(-1, 3)
    p = p.reshape(-1, 3)
    return p, f, uv.reshape(-1, 2), p.copy()


def test_sphere_tangents_are_unit_orthogonal_and_follow_u():
    p, f, uv, n = latitude_band()
    t = vertex_tangents(p, f, uv, n)
    np.testing.assert_allclose(np.linalg.norm(t[:, :3], axis=1), 1.0, atol=1e-12)
    assert np.abs(np.sum(t[:, :3] * n, axis=1)).max() < 1e-12
    assert np.all(t[:, 3] == 1.0)
    # u runs eastwards: T is the azimuthal direction, B = N x T the northward one
    east = np.column_stack([-p[:, 1], p[:, 0], np.zeros(len(p))])
    east /= np.linalg.norm(east, axis=1, keepdims=True)
    assert np.sum(t[:, :3] * east, axis=1).min() > 0.99  # chords of the faces at the rims
    assert np.sum(bitangents(t, n) * [0.0, 0.0, 1.0], axis=1).min() > 0.4
    # mirrored in u: T turns westwards and the frame is left-handed
    t = vertex_tangents(p, f, np.column_stack([1.0 - uv[:, 0], uv[:, 1]]), n)
    assert np.sum(t[:, :3] * east, axis=1).max() < -0.99 and np.all(t[:, 3] == -1.0)
    assert np.sum(bitangents(t, n) * [0.0, 0.0, 1.0], axis=1).min() > 0.4


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("mode", ["solid", "surface"])
@pytest.mark.parametrize("mirrored", [False, True])
def test_bake_normal_map_on_a_plane_is_the_bumped_gradient(device, mode, mirrored):
    v, f, uv, n = plane(0.3, mirrored)
    noise = GaborNoise(frequency=3.0, impulses=8.0, seed=7)
    res, s = 32, 0.02
    r = bake.bake(
        v, f, noise, res, mode, uvs=uv, vertex_normals=n, device=device, normal_strength=s
    )
    assert r.normal_texture.shape == (res, res, 3) and r.vertex_tangents.shape == (4, 4)
    np.testing.assert_allclose(np.linalg.norm(r.normal_texture, axis=2), 1.0, atol=1e-5)
    assert np.all(r.normal_texture[~r.padded_mask] == (0.0, 0.0, 1.0))
    # the texels' footprints: 0.5 [dP/du, dP/dv] / R of the one affine chart
    p = r.points[r.mask].astype(np.float64)
    edges = np.column_stack([uv[1] - uv[0], uv[3] - uv[0]])
    jac = np.column_stack([v[1] - v[0], v[3] - v[0]]) @ np.linalg.inv(edges)  # [dP/du dP/dv]
    fp = np.broadcast_to(0.5 / res * jac, (len(p), 3, 2))
    if mode == "solid":
        g = noise.evaluate(p, footprint=fp, mode="solid", device=device, output="gradient")[:, :2]
    else:
        # on z = 0 the surface frame of +z is (x, y) (analytic.tangent_frame)
        normals = np.tile(n[0], (len(p), 1))
        g = noise.evaluate(p, normals, fp, "surface", device=device, output="gradient")
    want = np.column_stack([-s * g, np.ones(len(p))])
    want /= np.linalg.norm(want, axis=1, keepdims=True)
    # the map's tangent-space normal, in world axes through the plane's frame (T, B, N)
    t = r.vertex_tangents[0]
    b = t[3] * np.cross(n[0], t[:3])
    c = r.normal_texture[r.mask].astype(np.float64)
    world = c[:, :1] * t[:3] + c[:, 1:2] * b + c[:, 2:3] * n[0]
    np.testing.assert_allclose(world, want, atol=2e-5)
    assert np.median(np.linalg.norm(want[:, :2], axis=1)) > 0.1  # relief worth checking
    # the noise map is the same bake's
    plain = bake.bake(v, f, noise, res, mode, uvs=uv, vertex_normals=n, device=device)
    np.testing.assert_array_equal(plain.texture, r.texture)
    assert plain.normal_texture is None and plain.vertex_tangents is None


def test_bake_refuses_a_strength_that_is_not_finite():
    v, f, uv, n = plane()
    with pytest.raises(ValueError, match="^normal_strength:"):
        bake.bake(v, f, GaborNoise(), 8, uvs=uv, device="cpu", normal_strength=float("nan"))


@wp.kernel
def _tangent_basis_kernel(
    n: wp.array(dtype=wp.vec3), t1: wp.array(dtype=wp.vec3), t2: wp.array(dtype=wp.vec3)
):
    tid = wp.tid()
    a, b = frame.tangent_basis(n[tid])
    t1[tid] = a
    t2[tid] = b


@pytest.mark.parametrize("device", DEVICES)
def test_the_device_tangent_frame_is_the_numpy_one(device):
    """`frame.tangent_basis` (what the surface kernels, bakes and renders use) and its
    numpy twins give one frame: orthonormal with the normal, continuous but at -z."""
    rng = np.random.default_rng(4)
    n = rng.normal(size=(4000, 3))
    n[:4] = [[0, 0, 1], [0, 0, -1], [1, 0, 0], [0, 1e-3, -1]]
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    n32 = n.astype(np.float32)
    args = [wp.array(n32, dtype=wp.vec3, device=device)]
    out = [wp.empty(len(n), dtype=wp.vec3, device=device) for _ in range(2)]
    wp.launch(_tangent_basis_kernel, dim=len(n), inputs=args, outputs=out, device=device)
    t1, t2 = frame.tangent_frames(n32)
    np.testing.assert_allclose(out[0].numpy(), t1, atol=2e-6)
    np.testing.assert_allclose(out[1].numpy(), t2, atol=2e-6)
    for k in (0, 1, 5):
        a, b = frame.tangent_frame(n[k])
        np.testing.assert_array_equal(a, frame.tangent_frames(n[k : k + 1])[0][0])
        np.testing.assert_array_equal(b, frame.tangent_frames(n[k : k + 1])[1][0])
    gram = np.stack([t1, t2, n32], axis=1)
    np.testing.assert_allclose(
        gram @ np.swapaxes(gram, 1, 2), np.broadcast_to(np.eye(3), (len(n), 3, 3)), atol=1e-6
    )

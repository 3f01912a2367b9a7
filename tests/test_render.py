"""Ray-cast renders (CPU): geometry against closed forms, footprints, filtering, shading."""

import math

import numpy as np
import pytest
import trimesh

from warp_kernels import GaborNoise, interaction, raycast, render, shading
from warp_kernels.camera import Camera, frame_mesh
from warp_kernels.film import film_positions, film_samples
from warp_kernels.mesh import RayMesh

DEV = "cpu"


@pytest.fixture(scope="module", autouse=True)
def _load():
    render.load(DEV)


def plane(half=1000.0):
    v = np.array([[-half, 0, -half], [half, 0, -half], [half, 0, half], [-half, 0, half]])
    f = np.array([[0, 2, 1], [0, 3, 2]])
    return v, f


def sphere(subdivisions=3):
    m = trimesh.creation.icosphere(subdivisions=subdivisions)
    v = np.asarray(m.vertices)
    return v, np.asarray(m.faces), v / np.linalg.norm(v, axis=1, keepdims=True)


def horizon_camera(size=64):
    return Camera(
        position=(0.0, 1.0, 0.0),
        look_at=(0.0, 1.0 - math.tan(math.radians(6.0)), -1.0),
        fov_deg=40.0,
        width=size,
        height=size,
    )


def plane_hits(camera, p_film):
    """Exact ray-plane (y = 0) hits for film positions, float64."""
    r = camera.rays(p_film)
    t = -r["origin"][:, 1] / r["direction"][:, 1]
    return r["origin"] + t[:, None] * r["direction"], t


def test_world_from_camera_is_a_rigid_frame_looking_at_the_target():
    cam = Camera(position=(1.0, 2.0, 3.0), look_at=(-2.0, 0.5, 1.0), up=(0.0, 1.0, 0.0))
    m = cam.world_from_camera()
    r = m[:3, :3]
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
    fwd = np.array([-3.0, -1.5, -2.0]) / np.linalg.norm([-3.0, -1.5, -2.0])
    np.testing.assert_allclose(m[:3, 2], fwd, atol=1e-12)
    assert m[1, 1] > 0  # camera up has a positive world-up part
    # the centre of the film looks along forward; the top-left corner up and left
    rays = cam.rays([[cam.width / 2, cam.height / 2], [0.0, 0.0]])
    np.testing.assert_allclose(rays["direction"][0], fwd, atol=1e-12)
    corner = rays["direction"][1] @ r
    half = math.tan(math.radians(cam.fov_deg) / 2)
    np.testing.assert_allclose(corner, [-half, half, 1.0], atol=1e-12)
    # pbrt-v4's offset rays: one pixel right, one pixel down (film y is image-down)
    step = cam.pixel_scale()
    np.testing.assert_allclose(rays["rx_direction"] - rays["direction"], [step * m[:3, 0]] * 2)
    np.testing.assert_allclose(rays["ry_direction"] - rays["direction"], [-step * m[:3, 1]] * 2)
    np.testing.assert_array_equal(rays["rx_origin"], rays["origin"])


def test_frame_mesh_sees_the_whole_mesh_from_three_quarters():
    v, f, _ = sphere(2)
    v = v * 2.0 + np.array([5.0, -1.0, 3.0])
    cam = frame_mesh(v, width=80, height=60)
    pos = np.array(cam.position)
    d = (pos - np.array(cam.look_at)) / np.linalg.norm(pos - np.array(cam.look_at))
    assert d[0] > 0.5 and d[2] > 0.5 and 0.3 < d[1] < 0.7
    r = render.render(v, f, GaborNoise(), cam, device=DEV)
    assert r.mask.shape == (60, 80) and r.color.shape == (60, 80, 3)
    # fully inside, not touching the border, and filling a good part of the height
    assert r.mask[0].sum() == r.mask[-1].sum() == r.mask[:, 0].sum() == r.mask[:, -1].sum() == 0
    rows = np.flatnonzero(r.mask.any(axis=1))
    assert rows[-1] - rows[0] > 0.8 * 60


def test_plane_depth_and_footprint_match_the_ray_plane_jacobian():
    v, f = plane()
    cam = horizon_camera(48)
    mesh = RayMesh(v, f, device=DEV)
    p_film = cam.pixel_centres()
    ctx = raycast.texture_context(mesh, cam, p_film)
    p, t = plane_hits(cam, p_film)
    hit = (t > 0) & (np.abs(p[:, 0]) < 999) & (np.abs(p[:, 2]) < 999)
    assert np.array_equal(ctx["mask"].astype(bool), hit)
    np.testing.assert_allclose(ctx["depth"][hit], t[hit], rtol=2e-4)
    np.testing.assert_allclose(ctx["p"][hit], p[hit], rtol=2e-4, atol=1e-4)
    np.testing.assert_allclose(ctx["n"][hit], np.tile([0, 1, 0], (hit.sum(), 1)), atol=1e-6)
    # central differences of the exact hit: dp/dx, dp/dy
    h = 1e-3
    for axis, name in ((0, "dpdx"), (1, "dpdy")):
        step = np.zeros(2)
        step[axis] = h
        dp = (plane_hits(cam, p_film + step)[0] - plane_hits(cam, p_film - step)[0]) / (2 * h)
        near = hit & (t < 50)
        np.testing.assert_allclose(ctx[name][near], dp[near], rtol=2e-3, atol=1e-5)
    # the footprint handed to the noise: J = 0.5 [dp/dx, dp/dy]
    j = interaction.footprints({k: a[hit] for k, a in ctx.items()}, "surface")
    np.testing.assert_allclose(j[:, :, 0], 0.5 * ctx["dpdx"][hit])
    assert j.shape == (hit.sum(), 3, 2)


def test_sphere_depth_normals_and_coverage_match_the_sphere():
    v, f, n = sphere(4)
    cam = Camera(position=(0.0, 0.0, 4.0), look_at=(0, 0, 0), fov_deg=40.0, width=64, height=64)
    r = render.render(v, f, GaborNoise(), cam, vertex_normals=n, device=DEV)
    rays = cam.rays(cam.pixel_centres())
    o, d = rays["origin"], rays["direction"]
    b = np.sum(o * d, 1)
    c = np.sum(o * o, 1) - 1.0
    a = np.sum(d * d, 1)
    disc = b * b - a * c
    hit = disc > 0
    t = (-b - np.sqrt(np.where(hit, disc, 0))) / a
    mask = r.mask.ravel() > 0
    # the icosphere is inscribed: it covers the disc but for a rim of chords
    assert mask.sum() == pytest.approx(hit.sum(), rel=0.03)
    assert not np.any(mask & ~hit)
    # away from the rim: depth and smooth normals of the unit sphere
    p = o + t[:, None] * d
    facing = hit & mask & (-np.sum(p * d, 1) / np.linalg.norm(d, axis=1) > 0.5)
    np.testing.assert_allclose(r.depth.ravel()[facing], t[facing], atol=0.01)
    cos = np.sum(r.normal.reshape(-1, 3)[facing] * p[facing], 1)
    assert cos.min() > 0.9995
    assert np.all(np.isinf(r.depth.ravel()[~mask]))
    np.testing.assert_allclose(r.color.reshape(-1, 3)[~mask], 1.0)


def test_uv_differentials_of_a_fronto_parallel_quad():
    # quad z = 0, x, y in [-1, 1], uv = ((x + 1) / 2, (y + 1) / 2), camera on the z axis
    v = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], dtype=float)
    f = np.array([[0, 1, 2], [0, 2, 3]])
    uv = (v[:, :2] + 1) / 2
    cam = Camera(position=(0, 0, 3.0), look_at=(0, 0, 0), fov_deg=30.0, width=40, height=30)
    mesh = RayMesh(v, f, uvs=uv, device=DEV)
    ctx = raycast.texture_context(mesh, cam)
    hit = ctx["mask"] > 0
    assert hit.mean() > 0.3
    s = 3.0 * cam.pixel_scale()  # world size of one pixel at depth 3
    np.testing.assert_allclose(ctx["uv"][hit], (ctx["p"][hit][:, :2] + 1) / 2, atol=1e-5)
    np.testing.assert_allclose(ctx["duvdx"][hit], np.tile([s / 2, 0], (hit.sum(), 1)), atol=1e-6)
    # y down on the film is -v
    np.testing.assert_allclose(ctx["duvdy"][hit], np.tile([0, -s / 2], (hit.sum(), 1)), atol=1e-6)


def quad_hits(v: np.ndarray, cam: Camera) -> dict[str, np.ndarray]:
    """numpy, independent of the ray kernels: each pixel centre's ray against the plane of a
    planar quad, p = o + t d with t = n.(v0 - o) / n.d, d = forward + x s right - y s up
    (the camera's documented model); dp/dx and dp/dy are the derivatives of that hit with
    respect to the film position, by central differences (float64, step 1e-4 pixel)."""
    w, h = cam.width, cam.height
    j, i = np.mgrid[0:h, 0:w]
    eye = np.asarray(cam.position, dtype=np.float64)
    fwd = np.asarray(cam.look_at) - eye
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, cam.up)
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    s = math.tan(math.radians(cam.fov_deg) / 2.0) / (h / 2.0)
    x = (i.ravel() + 0.5 - w / 2.0)[:, None]
    y = (j.ravel() + 0.5 - h / 2.0)[:, None]
    d = fwd + x * s * right - y * s * up
    n = np.cross(v[1] - v[0], v[2] - v[0])
    n /= np.linalg.norm(n)
    n = -n if n @ fwd > 0 else n  # facing the camera

    def hit(direction):
        return eye + ((v[0] - eye) @ n / (direction @ n))[:, None] * direction

    p = hit(d)
    lo, hi = v.min(axis=0), v.max(axis=0)
    margin = np.minimum(p[:, 0] - lo[0], hi[0] - p[:, 0])
    margin = np.minimum(margin, np.minimum(p[:, 1] - lo[1], hi[1] - p[:, 1]))
    eps = 1e-4
    return {
        "p": p,
        "n": np.tile(n, (len(p), 1)),
        "dpdx": (hit(d + eps * s * right) - hit(d - eps * s * right)) / (2 * eps),
        "dpdy": (hit(d - eps * s * up) - hit(d + eps * s * up)) / (2 * eps),
        "margin": margin,  # > 0 inside the quad (its xy extent), < 0 outside
    }


@pytest.mark.parametrize("mode", ["uv", "solid", "surface"])
def test_render_values_are_the_noise_of_the_texture_context(mode):
    """A tilted quad: uv mode is planar noise over uv with the uv footprint, solid and
    surface the 3D noise at p with the footprint J = 0.5 [dp/dx, dp/dy] (and the normal),
    everything computed here in numpy from the camera model and the plane, not by the
    render's kernels; dropping either column of J would move the values far beyond the
    tolerance (float32 hit points move a value by about |grad| 1e-6)."""
    v = np.array([[-1, -1, 0], [1, -1, 0.5], [1, 1, 0.5], [-1, 1, 0]], dtype=float)
    f = np.array([[0, 1, 2], [0, 2, 3]])
    uv = (v[:, :2] + 1) * 3.0
    noise = GaborNoise(frequency=3.0, seed=2)
    cam = Camera(position=(0.5, 0.3, 3.0), look_at=(0, 0, 0), fov_deg=30.0, width=24, height=24)
    r = render.render(v, f, noise, cam, mode=mode, uvs=uv, device=DEV)
    ref = quad_hits(v, cam)
    clear = np.abs(ref["margin"]) > 1e-3  # pixels whose centre is not on the quad's edge
    hit = ref["margin"] > 0
    np.testing.assert_array_equal((r.mask.ravel() > 0)[clear], hit[clear])
    hit &= clear
    assert hit.mean() > 0.3
    p, n = ref["p"][hit], ref["n"][hit]
    jac = 0.5 * np.stack([ref["dpdx"][hit], ref["dpdy"][hit]], axis=-1)  # (n, 3, 2)
    if mode == "uv":  # uv = 3 (x + 1, y + 1): the uv footprint is 3 J's xy rows
        points, jac, extra = 3.0 * (p[:, :2] + 1.0), 3.0 * jac[:, :2], {"mode": "planar"}
    elif mode == "solid":
        points, extra = p, {"mode": "solid"}
    else:
        points, extra = p, {"mode": "surface", "normals": n}

    def expect(footprint):
        return noise.evaluate(points, footprint=footprint, device=DEV, **extra)

    got = r.value.ravel()[hit]
    want = expect(jac)
    sigma = render.noise_sigma(noise, mode)
    np.testing.assert_allclose(got, want, atol=1e-4 * sigma)
    assert np.abs(want).max() > 0.3 * sigma
    for column in (0, 1):
        one = jac.copy()
        one[:, :, column] = 0.0
        assert np.sqrt(np.mean((expect(one) - want) ** 2)) > 100 * 1e-4 * sigma
    if mode == "uv":
        with pytest.raises(ValueError, match="^uvs:"):
            render.render(v, f, noise, cam, mode="uv", device=DEV)


def test_shading_is_the_colormap_times_lambert_plus_ambient():
    v, f, n = sphere(2)
    noise = GaborNoise(frequency=3.0, seed=1)
    cm = shading.Colormap(stops=((-1.0, (0.0, 0.2, 1.0)), (0.0, (1.0, 1.0, 1.0)), (1.0, (1, 0, 0))))
    light = shading.Light(direction=(0.0, 0.0, 1.0), intensity=0.6, ambient=0.3)
    cam = Camera(position=(0, 0, 4.0), look_at=(0, 0, 0), width=32, height=32)
    r = render.render(
        v,
        f,
        noise,
        cam,
        colormap=cm,
        light=light,
        background=(0.1, 0.2, 0.3),
        vertex_normals=n,
        device=DEV,
    )
    m = r.mask > 0
    albedo = shading.colorize(r.value, render.noise_sigma(noise, "surface"), cm)
    shade = 0.3 + 0.6 * np.clip(r.normal[..., 2], 0, None)
    np.testing.assert_allclose(r.color[m], (albedo * shade[..., None])[m], atol=1e-5)
    np.testing.assert_allclose(r.color[~m], np.tile([0.1, 0.2, 0.3], ((~m).sum(), 1)), atol=1e-6)
    # both ends of the map are reached: values are normalised by k sigma, not clipped away
    assert r.color[m][:, 2].max() > 0.5 and r.color[m][:, 1].min() < 0.2


def test_filtering_removes_far_field_aliasing_on_the_horizon_plane():
    v, f = plane()
    cam = horizon_camera(48)
    noise = GaborNoise(frequency=2.0, seed=3)
    mesh = RayMesh(v, f, device=DEV)
    sigma = render.noise_sigma(noise, "surface")
    ref = render.render_mesh(mesh, noise, cam, spp=64, filtered=False)
    fil = render.render_mesh(mesh, noise, cam, spp=1, filtered=True)
    unf = render.render_mesh(mesh, noise, cam, spp=1, filtered=False)
    valid = ref.mask >= 1
    far = valid & (fil.depth > np.quantile(fil.depth[valid], 2 / 3))
    near = valid & (fil.depth < np.quantile(fil.depth[valid], 1 / 3))

    def rmse(a, m):
        return float(np.sqrt(np.mean((a.value[m] - ref.value[m]) ** 2)) / sigma)

    # far away point samples alias to full-variance noise; the filtered sample does not
    assert rmse(unf, far) > 0.5
    assert rmse(fil, far) < 0.25 * rmse(unf, far)
    # up close the footprint is small and both agree with the reference
    assert rmse(fil, near) < 0.1
    # the far field of the filtered render is smooth: close to the reference's mean
    assert fil.value[far].std() < 0.5 * unf.value[far].std()


def test_filtered_samples_split_the_pixel_filter():
    # spp > 1 filtered (positions and footprints of sigma 0.5/sqrt 2) matches spp = 1 filtered
    v, f = plane()
    cam = horizon_camera(32)
    noise = GaborNoise(frequency=2.0, seed=4)
    mesh = RayMesh(v, f, device=DEV)
    one = render.render_mesh(mesh, noise, cam, spp=1)
    many = render.render_mesh(mesh, noise, cam, spp=16)
    m = (one.mask >= 1) & (many.mask >= 1)
    sigma = render.noise_sigma(noise, "surface")
    err = np.sqrt(np.mean((one.value[m] - many.value[m]) ** 2)) / sigma
    assert err < 0.06
    np.testing.assert_array_less(np.abs(many.mask - one.mask), 1.0 + 1e-6)
    assert many.mask[(many.mask > 0) & (many.mask < 1)].size > 0  # silhouette coverage


def test_film_samples_are_gaussian_with_the_pixel_filters_sigma():
    pixels = np.arange(4000)
    s = np.concatenate([film_samples(pixels, k, 0.5, seed=1) for k in range(16)])
    assert abs(float(s.mean())) < 0.01
    np.testing.assert_allclose(s.std(axis=0), 0.5, rtol=0.03)
    # a pixel's samples are low-discrepancy: their mean is much closer to 0 than iid's
    per_pixel = np.stack([film_samples(pixels, k, 0.5, seed=1) for k in range(16)])
    assert per_pixel.mean(axis=0).std() < 0.5 * 0.5 / np.sqrt(16)


def test_film_kernel_matches_its_numpy_twin():
    cam = Camera(width=37, height=11)
    for spp, sample in ((1, 0), (8, 5)):
        p = film_positions(cam, 100, 200, sample, spp, 0.5, 7, DEV).numpy()
        pix = np.arange(100, 300)
        centre = np.stack([pix % 37 + 0.5, pix // 37 + 0.5], 1)
        want = centre + (film_samples(pix, sample, 0.5, seed=7) if spp > 1 else 0)
        np.testing.assert_allclose(p, want, atol=2e-4)


def test_non_finite_and_huge_derivatives_are_sanitized():
    # a plane seen edge-on: n . d = 0 for rays grazing it
    v, f = plane(10.0)
    cam = Camera(position=(0, 1e-4, 30.0), look_at=(0, 1e-4, 0), width=16, height=16)
    ctx = raycast.texture_context(RayMesh(v, f, device=DEV), cam)
    for k in ("dpdx", "dpdy"):
        assert np.all(np.isfinite(ctx[k]))
        assert np.linalg.norm(ctx[k], axis=1).max() <= 1e3 * np.sqrt(800) * (1 + 1e-5)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"spp": 0}, "spp"),
        ({"mode": "volume"}, "mode"),
        ({"background": (1, 2)}, "background"),
        ({"faces": [[0, 1, 9]]}, "faces"),
        ({"vertex_normals": np.zeros((2, 3))}, "vertex_normals"),
        ({"vertices": [[0, 0, 0], [1, 0, 0], [0, 1e20, 0], [0, 0, 1]]}, "vertices"),
        ({"faces": [[0, 1.5, 2]]}, "faces"),
    ],
)
def test_bad_render_arguments_name_the_field(kwargs, field):
    v, f = plane()
    args = {"vertices": v, "faces": f, "noise": GaborNoise(), "device": DEV, **kwargs}
    with pytest.raises(ValueError, match=f"^{field}"):
        render.render(**args)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"fov_deg": 0.0}, "camera.fov_deg"),
        ({"look_at": (0, 0, 5.0)}, "camera.look_at"),
        ({"up": (0, 0, 1.0)}, "camera.up"),
        ({"width": 0}, "camera.width"),
        ({"position": (0, float("nan"), 1)}, "camera.position"),
    ],
)
def test_bad_cameras_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=f"^{field}"):
        Camera(**{"position": (0, 0, 5.0), "look_at": (0, 0, 0), **kwargs})


def test_bad_colormaps_and_lights():
    with pytest.raises(ValueError, match="^colormap.stops"):
        shading.Colormap(stops=((0.0, (1, 1, 1)),))
    with pytest.raises(ValueError, match="^colormap.stops"):
        shading.Colormap(stops=((1.0, (1, 1, 1)), (0.0, (0, 0, 0))))
    with pytest.raises(ValueError, match="^light.direction"):
        shading.Light(direction=(0, 0, 0))


def test_progress_counts_tile_passes_and_can_cancel():
    v, f, n = sphere(1)
    cam = Camera(position=(0, 0, 4.0), look_at=(0, 0, 0), width=16, height=16)
    mesh = RayMesh(v, f, n, device=DEV)
    calls = []
    r = render.render_mesh(
        mesh,
        GaborNoise(),
        cam,
        spp=3,
        tile_pixels=64,
        progress=lambda done, total: calls.append((done, total)),
    )
    assert calls == [(k, 12) for k in range(1, 13)]  # 4 tiles of 4 rows, 3 samples each
    assert r.camera == cam

    class Cancelled(Exception):
        pass

    def cancel(done, total):
        if done == 2:
            raise Cancelled

    with pytest.raises(Cancelled):
        render.render_mesh(mesh, GaborNoise(), cam, spp=3, tile_pixels=64, progress=cancel)

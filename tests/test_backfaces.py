"""Shading seen from behind: a face is shaded with the normal on the camera's side, the
Lambert term of a light behind that face is zero (ambient alone), and the colour is the
numpy twin's albedo (ambient + intensity max(0, n . l)) with that normal, for a plane
seen from above and from below (with and without vertex normals) and an open tube seen
from its inside, lit from either side.
"""

import math

import numpy as np
import pytest

from warp_kernels import GaborNoise
from warp_kernels.render import Camera, Colormap, Light, noise_sigma, render
from warp_kernels.shading import colorize

NOISE = GaborNoise(frequency=3.0, impulses=8.0, seed=9)
COLORMAP = Colormap()


def plane():
    """The quad z = 0, |x|, |y| <= 1, wound counter-clockwise seen from +z."""
    v = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], dtype=float)
    return v, np.array([[0, 1, 2], [0, 2, 3]]), np.tile([0.0, 0.0, 1.0], (4, 1))


def tube(segments=96):
    """An open cylinder of radius 1 about z, z in [-2, 2], normals pointing out."""
    a = 2 * math.pi * np.arange(segments) / segments
    ring = np.stack([np.cos(a), np.sin(a)], 1)
    v = np.concatenate([np.c_[ring, np.full(segments, z)] for z in (-2.0, 2.0)])
    i = np.arange(segments)
    j = (i + 1) % segments
    f = np.concatenate(
        [np.stack([i, j, j + segments], 1), np.stack([i, j + segments, i + segments], 1)]
    )
    n = np.c_[v[:, :2], np.zeros(len(v))]
    return v, f, n


def check(mesh, camera, light_dir, normals: bool, expect_normal):
    v, f, n = mesh
    light = Light(direction=light_dir, intensity=0.7, ambient=0.25)
    r = render(
        v,
        f,
        NOISE,
        camera,
        mode="solid",
        colormap=COLORMAP,
        light=light,
        vertex_normals=n if normals else None,
        device="cpu",
    )
    hit = r.mask > 0.5
    assert hit.mean() > 0.5
    rays = camera.rays(camera.pixel_centres())
    d = rays["direction"].reshape(*hit.shape, 3)
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    normal = r.normal[hit].astype(np.float64)
    # the normal on the camera's side of the face, and the geometry's (up to faceting)
    want = expect_normal(rays["origin"].reshape(*hit.shape, 3)[hit], d[hit])
    assert np.min(np.sum(normal * want, 1)) > 0.99
    assert np.min(-np.sum(normal * d[hit], 1)) > 0.0
    # the colour: the twin's albedo times ambient + intensity max(0, n . l)
    l = np.asarray(light.direction)
    lambert = light.ambient + light.intensity * np.maximum(0.0, normal @ l)
    albedo = colorize(r.value[hit], noise_sigma(NOISE, "solid"), COLORMAP).astype(np.float64)
    np.testing.assert_allclose(r.color[hit], albedo * lambert[:, None], atol=2e-4)
    return float(np.mean(normal @ l > 0))


ABOVE = Camera(position=(0.2, 0.1, 3.0), look_at=(0, 0, 0), fov_deg=25.0, width=20, height=20)
BELOW = Camera(position=(0.2, 0.1, -3.0), look_at=(0, 0, 0), fov_deg=25.0, width=20, height=20)
UP = (0.3, 0.2, 1.0)
DOWN = (0.3, 0.2, -1.0)


@pytest.mark.parametrize("normals", [False, True], ids=["flat", "vertex-normals"])
@pytest.mark.parametrize(
    "camera, light, side, lit",
    [
        (ABOVE, UP, 1.0, True),
        (ABOVE, DOWN, 1.0, False),
        (BELOW, DOWN, -1.0, True),
        (BELOW, UP, -1.0, False),
    ],
    ids=["above-lit", "above-light-behind", "below-lit", "below-light-behind"],
)
def test_a_plane_from_either_side(camera, light, side, lit, normals):
    def facing(origin, d):
        return np.tile([0.0, 0.0, side], (len(d), 1))

    lit_fraction = check(plane(), camera, light, normals, facing)
    assert lit_fraction == (1.0 if lit else 0.0)


INSIDE = Camera(
    position=(-0.5, 0.0, 0.0),
    look_at=(1.0, 0.0, 0.0),
    up=(0, 0, 1),
    fov_deg=50.0,
    width=20,
    height=20,
)


def inward(origin, d):
    # the ray's exit through the cylinder |p_xy| = 1 (it starts inside), normal -p_xy
    a = np.sum(d[:, :2] ** 2, 1)
    b = np.sum(origin[:, :2] * d[:, :2], 1)
    c = np.sum(origin[:, :2] ** 2, 1) - 1.0
    t = (-b + np.sqrt(b * b - a * c)) / a
    p = origin + t[:, None] * d
    return np.c_[-p[:, :2], np.zeros(len(p))] / np.linalg.norm(p[:, :2], axis=1, keepdims=True)


@pytest.mark.parametrize("normals", [False, True], ids=["flat", "vertex-normals"])
@pytest.mark.parametrize(
    "light, lit", [((-1.0, 0.1, 0.2), True), ((1.0, 0.1, 0.2), False)], ids=["lit", "light-behind"]
)
def test_an_open_tube_from_inside(light, lit, normals):
    lit_fraction = check(tube(), INSIDE, light, normals, inward)
    assert lit_fraction == (1.0 if lit else 0.0)

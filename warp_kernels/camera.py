"""A pinhole camera that makes rays with differentials (pbrt-v4 `cameras.h`, `ray.h`).

Camera space has x to the right, y up and z along the view axis (pbrt's left-handed
convention), so `world_from_camera` has the columns (right, up, forward, position). Film
coordinates `p_film` are in pixels with the origin at the top-left corner of the image and y
down; the centre of pixel (i, j) is (i + 0.5, j + 0.5).

A ray through p_film has the un-normalised direction

    d(p_film) = forward + (x - W/2) s right - (y - H/2) s up,   s = tan(fov/2) / (H/2),

which is linear in p_film, so its differentials dd/dx = s right and dd/dy = -s up are the
same for every pixel; the one-pixel offset rays of pbrt-v4 are (origin, d + dd/dx) and
(origin, d + dd/dy). The hit code (`raycast.py`) transfers them onto the tangent plane.
Because d . forward = 1, the ray parameter t of this direction is the camera-space depth z.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import warp as wp

from .args import ArgumentError, check_int, check_vec3

# the default three-quarter view: 45 degrees around the up axis, 30 degrees above it
_COS30 = math.cos(math.radians(30.0))
THREE_QUARTER = (_COS30 * math.sqrt(0.5), 0.5, _COS30 * math.sqrt(0.5))
MAX_SIZE = 16384
MAX_FOV_DEG = 179.0  # the vertical field of view's bound, (0, MAX_FOV_DEG]


@wp.struct
class CameraParams:
    """What the ray kernels need: the origin, forward and the per-pixel direction steps."""

    origin: wp.vec3
    forward: wp.vec3
    d_dx: wp.vec3  # dd/dx: the direction's change per pixel to the right
    d_dy: wp.vec3  # dd/dy: per pixel down
    half_width: float
    half_height: float


@wp.func
def camera_ray_direction(cam: CameraParams, p_film: wp.vec2) -> wp.vec3:
    # un-normalised: forward + (x - W/2) dd/dx + (y - H/2) dd/dy
    return (
        cam.forward
        + (p_film[0] - cam.half_width) * cam.d_dx
        + (p_film[1] - cam.half_height) * cam.d_dy
    )


def _size(name: str, value) -> int:
    return check_int(name, value, 1, MAX_SIZE)


@dataclass(frozen=True)
class Camera:
    """A pinhole camera looking from `position` at `look_at`.

    Parameters
    ----------
    position, look_at, up : (3,) float
        World-space eye, target and up hint (need not be orthogonal to the view axis).
    fov_deg : float
        Vertical field of view in degrees, in (0, 179].
    width, height : int
        Image size in pixels.

    Raises ArgumentError("camera.<field>", ...) for degenerate cameras (eye on the target, up
    along the view axis, bad sizes), so that services can name the field.
    """

    position: tuple = (0.0, 0.0, 5.0)
    look_at: tuple = (0.0, 0.0, 0.0)
    up: tuple = (0.0, 1.0, 0.0)
    fov_deg: float = 40.0
    width: int = 512
    height: int = 512

    def __post_init__(self):
        pos = check_vec3("camera.position", self.position)
        tgt = check_vec3("camera.look_at", self.look_at)
        up = check_vec3("camera.up", self.up)
        if np.linalg.norm(tgt - pos) <= 1e-9 * max(1.0, np.linalg.norm(pos)):
            raise ArgumentError("camera.look_at", "must differ from camera.position")
        fwd = (tgt - pos) / np.linalg.norm(tgt - pos)
        if np.linalg.norm(up) == 0 or np.linalg.norm(np.cross(fwd, up / np.linalg.norm(up))) < 1e-6:
            raise ArgumentError("camera.up", "must be non-zero and not parallel to the view axis")
        try:
            fov = float(self.fov_deg)
        except (TypeError, ValueError) as exc:
            raise ArgumentError(
                "camera.fov_deg", f"must be a number, got {self.fov_deg!r}"
            ) from exc
        if not (math.isfinite(fov) and 0.0 < fov <= MAX_FOV_DEG):
            raise ArgumentError(
                "camera.fov_deg", f"must be in (0, {MAX_FOV_DEG:g}], got {self.fov_deg!r}"
            )
        object.__setattr__(self, "position", tuple(pos.tolist()))
        object.__setattr__(self, "look_at", tuple(tgt.tolist()))
        object.__setattr__(self, "up", tuple(up.tolist()))
        object.__setattr__(self, "fov_deg", fov)
        object.__setattr__(self, "width", _size("camera.width", self.width))
        object.__setattr__(self, "height", _size("camera.height", self.height))

    # -- frames ------------------------------------------------------------------------

    def world_from_camera(self) -> np.ndarray:
        """(4, 4) float64: camera space (x right, y up, z forward) to world space."""
        pos = np.asarray(self.position)
        fwd = np.asarray(self.look_at) - pos
        fwd /= np.linalg.norm(fwd)
        right = np.cross(fwd, np.asarray(self.up))
        right /= np.linalg.norm(right)
        up = np.cross(right, fwd)
        m = np.eye(4)
        m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = right, up, fwd, pos
        return m

    def pixel_scale(self) -> float:
        """s = tan(fov/2) / (H/2): the camera-space size of a pixel at depth 1."""
        return math.tan(math.radians(self.fov_deg) / 2.0) / (self.height / 2.0)

    def params(self) -> CameraParams:
        m = self.world_from_camera()
        s = self.pixel_scale()
        cam = CameraParams()
        cam.origin = wp.vec3(*m[:3, 3])
        cam.forward = wp.vec3(*m[:3, 2])
        cam.d_dx = wp.vec3(*(s * m[:3, 0]))
        cam.d_dy = wp.vec3(*(-s * m[:3, 1]))
        cam.half_width = 0.5 * self.width
        cam.half_height = 0.5 * self.height
        return cam

    # -- rays (numpy reference of camera_ray_direction) ---------------------------------

    def rays(self, p_film) -> dict[str, np.ndarray]:
        """Rays with differentials through film positions.

        Parameters
        ----------
        p_film : (n, 2) float, pixels (top-left origin, y down)

        Returns
        -------
        dict with ``origin`` (n, 3), ``direction`` (n, 3) un-normalised (forward component
        1, so t is camera depth), ``rx_origin``, ``ry_origin``, ``rx_direction``,
        ``ry_direction`` (n, 3): pbrt-v4's rays offset by one pixel in x and in y.
        """
        p = np.asarray(p_film, dtype=np.float64).reshape(-1, 2)
        m = self.world_from_camera()
        s = self.pixel_scale()
        d_dx, d_dy = s * m[:3, 0], -s * m[:3, 1]
        d = (
            m[:3, 2][None, :]
            + (p[:, :1] - 0.5 * self.width) * d_dx[None, :]
            + (p[:, 1:] - 0.5 * self.height) * d_dy[None, :]
        )
        o = np.broadcast_to(m[:3, 3], d.shape).copy()
        return {
            "origin": o,
            "direction": d,
            "rx_origin": o.copy(),
            "ry_origin": o.copy(),
            "rx_direction": d + d_dx,
            "ry_direction": d + d_dy,
        }

    def pixel_centres(self) -> np.ndarray:
        """(H*W, 2) float32: p_film of every pixel centre, row-major (row = y)."""
        ys, xs = np.mgrid[0 : self.height, 0 : self.width].astype(np.float32)
        return np.stack([xs.ravel() + 0.5, ys.ravel() + 0.5], axis=1)


def bounding_box(vertices) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) (3,) of (n, 3) vertices, n > 0: one strided min and max per column, which
    numpy runs several times faster than a reduction over axis 0 of an (n, 3) array (29 ->
    4 ms for 655 k vertices here). NaN in a column makes its bounds NaN."""
    v = np.asarray(vertices)
    lo = np.array([v[:, k].min() for k in range(v.shape[1])], dtype=np.float64)
    hi = np.array([v[:, k].max() for k in range(v.shape[1])], dtype=np.float64)
    return lo, hi


def frame_mesh(
    vertices,
    width: int = 512,
    height: int = 512,
    fov_deg: float = 40.0,
    view=THREE_QUARTER,
    up=(0.0, 1.0, 0.0),
    margin: float = 1.05,
) -> Camera:
    """A camera that frames a mesh's bounding box from a three-quarter view.

    The sphere about the bounding box's centre c holding every vertex (radius R) must fit the
    narrower of the two fields of view: the eye sits at c + view R margin / sin(fov_min / 2),
    looking at c, with +y up (glTF's convention).

    Parameters
    ----------
    vertices : (n, 3) float
    view : (3,) float, direction from the centre towards the eye
    """
    v = np.asarray(vertices, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
        raise ArgumentError("vertices", f"expected shape (N, 3) with N > 0, got {v.shape}")
    lo, hi = bounding_box(v)  # NaN and inf anywhere reach the bounds
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise ArgumentError("vertices", "contains NaN or infinite values")
    centre = 0.5 * (lo + hi)
    # the bounding sphere about the box centre: tighter than the box's circumsphere
    d = v - centre
    radius = float(np.sqrt(np.einsum("ij,ij->i", d, d).max()))
    radius = max(radius, 1e-6 * max(1.0, float(np.abs(centre).max())))
    w = _size("camera.width", width)
    h = _size("camera.height", height)
    half_v = math.radians(float(fov_deg)) / 2.0
    half_h = math.atan(math.tan(half_v) * w / h)
    dist = radius * margin / math.sin(min(half_v, half_h))
    direction = check_vec3("view", view)
    direction /= np.linalg.norm(direction)
    return Camera(
        position=tuple(centre + dist * direction),
        look_at=tuple(centre),
        up=up,
        fov_deg=fov_deg,
        width=w,
        height=h,
    )

"""A texture's animation: its frames as one evaluation over space-time points.

Frame f of F is the noise at t_f = t0 + f T / F (t0 the request's `noise.time`, or 0; T
its loop), so the frames span one loop and the last runs into the first: the animation
loops. The frames' texels are one evaluation of F x (texels) points, each point its
texel's (u, v) and its frame's index, so that the work planner (`cost.plan_chunks`)
times, budgets and chunks them as it does any texture (413 and jobs as today), and
`SpaceTime` hands each frame's points to that frame's noise.
"""

from __future__ import annotations

import numpy as np

from warp_kernels.noise import ForwardingNoise


def frame_times(time: float | None, loop: float, frames: int) -> list[float]:
    """t_f = t0 + f T / F for f < F."""
    t0 = 0.0 if time is None else float(time)
    return [t0 + f * loop / frames for f in range(frames)]


class SpaceTime(ForwardingNoise):
    """Noise at points whose last coordinate is a frame index: the point's frame's noise
    at the other coordinates. Everything but `evaluate` is the first frame's (every
    frame's statistics are the same: `warp_kernels.animation`)."""

    def __init__(self, frames: list):
        super().__init__(frames[0])
        self.frames = frames

    def evaluate(
        self, points, normals=None, footprint=None, mode="solid", device=None, *, output="value"
    ):
        points = np.asarray(points)
        index = points[:, -1].astype(np.int64)
        space = points[:, :-1]
        out = None
        for f in np.unique(index):
            rows = np.flatnonzero(index == f)
            part = self.frames[int(f)].evaluate(
                space[rows],
                None if normals is None else normals[rows],
                None if footprint is None else footprint[rows],
                mode=mode,
                device=device,
                output=output,
            )
            if out is None:
                out = np.empty((len(points), *part.shape[1:]), dtype=np.float32)
            out[rows] = part
        if out is None:  # no points: the first frame says what shape an empty result has
            return self.noise.evaluate(space, normals, footprint, mode, device, output=output)
        return out


def frames_source(fetch, texels: int):
    """A chunk source over F frames of a texture's `texels` points (`fetch` the texture's
    own source): each chunk's points with their frame index as a last column."""

    def source(start: int, stop: int):
        pts, nrm, fps = [], [], []
        k = start
        while k < stop:
            f, a = divmod(k, texels)
            b = min(texels, a + stop - k)
            p, n, fp = fetch(a, b)
            pts.append(np.column_stack([p, np.full(len(p), f, dtype=np.float64)]))
            nrm.append(n)
            fps.append(fp)
            k += b - a
        normals = None if nrm[0] is None else np.concatenate(nrm)
        footprint = None if fps[0] is None else np.concatenate(fps)
        return np.concatenate(pts), normals, footprint

    return source


def flipbook_layout(frames: int) -> tuple[int, int]:
    """(rows, columns) of a flipbook atlas: columns = ceil(sqrt(F)), rows as few as hold F."""
    columns = int(np.ceil(np.sqrt(frames)))
    return -(-frames // columns), columns


def flipbook(frames: list[np.ndarray], rows: int, columns: int) -> np.ndarray:
    """The frames (H, W[, k]) tiled into one (rows H, columns W[, k]) atlas, frame f at
    row f // columns, column f % columns from the top left (the real-time engines'
    order: Unreal's SubUV, Unity's Texture Sheet Animation); cells past the last frame
    hold zeros."""
    h, w = frames[0].shape[:2]
    atlas = np.zeros((rows * h, columns * w, *frames[0].shape[2:]), dtype=frames[0].dtype)
    for f, frame in enumerate(frames):
        r, c = divmod(f, columns)
        atlas[r * h : (r + 1) * h, c * w : (c + 1) * w] = frame
    return atlas

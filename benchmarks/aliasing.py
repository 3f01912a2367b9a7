"""Aliasing vs detail on a plane receding to the horizon: clamping against Gabor filtering.

The 2011 paper's claim (and supplement Sec. 1's trade-off): frequency clamping of Perlin
and wavelet noise trades aliasing against detail loss, while filtered Gabor noise avoids
both. This renders the ground plane y = 0 seen by a pinhole camera at height `height`,
tilted so that the horizon lies just above the image, at 1 sample per pixel (the pixel
centre) for every noise x {unfiltered, clamped or filtered}, and a reference per noise:
the unfiltered noise averaged over `spp` samples per pixel drawn from the same Gaussian
pixel filter (sigma 0.5 pixel), each sample its own exact ray-plane hit.

The footprint at a pixel centre is exact for the linearised camera: with the ray
direction d(x, y), the hit P = o + t d, t = -o_y / d_y, and the ray-plane Jacobian
dP/dx = t (dd/dx - d (n . dd/dx) / (n . d)) (the same for y), the footprint's columns are
the 1-sigma axes of the pixel filter, J = 0.5 [dP/dx, dP/dy].

Per distance band (the nearest, middle and farthest thirds of the pixels by the distance
to their hit: near, mid, far) it prints, in units of the noise's standard deviation sigma:

* rmse: RMS difference to the reference (aliasing and lost detail both count);
* var: var(image) / var(reference), the ratio of the reference's variance kept; above 1
  is energy that the reference does not have (aliasing), below 1 is lost contrast;
* floor: the reference's own Monte Carlo error, the rmse a perfect image would get;
  var(reference) is corrected for it (and printed per band as `ref var`: how much detail
  the pixel filter leaves at that distance).

    .venv/bin/python benchmarks/aliasing.py --width 256 --height 128 --spp 64 \
        --png benchmarks/results/aliasing.png
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import pathlib
import sys
import tempfile
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
os.environ.setdefault("WARP_CACHE_PATH", str(ROOT / ".warp_cache"))

from warp_kernels import Fractal, GaborNoise, PerlinNoise, WaveletNoise  # noqa: E402

BANDS = ("near", "mid", "far")
PLANE_N = np.array([0.0, 1.0, 0.0])
PIXEL_SIGMA = 0.5


@dataclasses.dataclass
class Camera:
    """Pinhole camera at (0, height, 0) looking down +z, pitched down so that the horizon
    lies `horizon_px` pixels above the top row."""

    width: int = 256
    height_px: int = 128
    fov_y: float = math.radians(40.0)
    height: float = 1.0
    horizon_px: float = 4.0

    @property
    def k(self) -> float:
        """Film-plane units per pixel at unit focal distance."""
        return math.tan(0.5 * self.fov_y) / (0.5 * self.height_px)

    def frame(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(right, up, forward) of the camera in world space."""
        pitch = math.atan(self.k * (0.5 * self.height_px + self.horizon_px))
        forward = np.array([0.0, -math.sin(pitch), math.cos(pitch)])
        up = np.array([0.0, math.cos(pitch), math.sin(pitch)])
        return np.array([1.0, 0.0, 0.0]), up, forward

    def directions(self, px: np.ndarray, py: np.ndarray) -> np.ndarray:
        """Ray directions (n, 3) through film positions in pixels (y down, (0, 0) a corner)."""
        right, up, forward = self.frame()
        xs = (px - 0.5 * self.width) * self.k
        ys = (0.5 * self.height_px - py) * self.k
        return forward[None, :] + xs[:, None] * right[None, :] + ys[:, None] * up[None, :]

    def hits(self, px: np.ndarray, py: np.ndarray):
        """Ray-plane hits and their screen derivatives.

        Returns
        -------
        p : (n, 3) hit points (NaN where the ray misses the plane)
        dpdx, dpdy : (n, 3) derivatives of the hit per pixel step
        """
        right, up, _ = self.frame()
        o = np.array([0.0, self.height, 0.0])
        d = self.directions(px, py)
        dn = d @ PLANE_N
        miss = dn >= -1e-12
        t = np.where(miss, np.nan, -(o @ PLANE_N) / np.where(miss, -1.0, dn))
        p = o[None, :] + t[:, None] * d
        dd = {"x": right * self.k, "y": -up * self.k}
        deriv = []
        for key in ("x", "y"):
            ddk = dd[key]
            deriv.append(t[:, None] * (ddk[None, :] - d * ((ddk @ PLANE_N) / dn)[:, None]))
        return p, deriv[0], deriv[1]

    def pixel_grid(self) -> tuple[np.ndarray, np.ndarray]:
        """Pixel centres, row-major (height_px * width,)."""
        yy, xx = np.mgrid[0 : self.height_px, 0 : self.width]
        return xx.ravel() + 0.5, yy.ravel() + 0.5


def footprints(cam: Camera):
    """Pixel-centre hit points (n, 3) and footprints J = 0.5 [dP/dx, dP/dy] (n, 3, 2)."""
    px, py = cam.pixel_grid()
    p, dpdx, dpdy = cam.hits(px, py)
    return p, PIXEL_SIGMA * np.stack([dpdx, dpdy], axis=-1)


def evaluate(noise, p: np.ndarray, footprint, mode: str) -> np.ndarray:
    normals = np.broadcast_to(PLANE_N, p.shape) if mode == "surface" else None
    return noise.evaluate(p, normals=normals, footprint=footprint, mode=mode).astype(np.float64)


def reference(noise, cam: Camera, spp: int, mode: str, seed: int = 1, batch: int = 8):
    """Gaussian-filtered unfiltered noise: per-pixel mean and its Monte Carlo variance.

    Returns
    -------
    mean : (n,) float64, the average of `spp` samples with N(0, sigma^2) pixel offsets
    mc_var : (n,) float64, the variance of that mean (sample variance / spp)
    """
    rng = np.random.default_rng(seed)
    px, py = cam.pixel_grid()
    n = px.size
    s1 = np.zeros(n)
    s2 = np.zeros(n)
    count = np.zeros(n)
    for start in range(0, spp, batch):
        m = min(batch, spp - start)
        ox = rng.normal(0.0, PIXEL_SIGMA, (m, n))
        oy = rng.normal(0.0, PIXEL_SIGMA, (m, n))
        p, _, _ = cam.hits((px[None, :] + ox).ravel(), (py[None, :] + oy).ravel())
        ok = np.all(np.isfinite(p), axis=1)
        v = np.zeros(len(p))
        v[ok] = evaluate(noise, p[ok], None, mode)
        v = v.reshape(m, n)
        okm = ok.reshape(m, n)
        s1 += v.sum(axis=0)
        s2 += (v * v).sum(axis=0)
        count += okm.sum(axis=0)
    count = np.maximum(count, 1)
    mean = s1 / count
    var = np.maximum(s2 / count - mean * mean, 0.0)
    return mean, var / np.maximum(count - 1, 1)


def band_masks(cam: Camera) -> dict[str, np.ndarray]:
    """Masks (n,) of the near, mid and far thirds of the pixels by hit distance."""
    p, _ = footprints(cam)
    dist = np.linalg.norm(p - np.array([0.0, cam.height, 0.0]), axis=1)
    lo, hi = np.quantile(dist, [1.0 / 3.0, 2.0 / 3.0])
    return {"near": dist < lo, "mid": (dist >= lo) & (dist < hi), "far": dist >= hi}


def band_stats(img: np.ndarray, ref: np.ndarray, mc_var: np.ndarray, sigma: float, mask):
    """rmse, var ratio and the MC floor over one band, in units of sigma."""
    a = img[mask] / sigma
    r = ref[mask] / sigma
    floor = float(np.mean(mc_var[mask])) / sigma**2
    var_ref = max(float(np.var(r)) - floor, 1e-12)
    return {
        "rmse": float(np.sqrt(np.mean((a - r) ** 2))),
        "var": float(np.var(a)) / var_ref,
        "floor": math.sqrt(floor),
        "var_ref": var_ref,
    }


def make_noises(frequency: float, octaves: int, seed: int, tile_size: int):
    """Gabor, Perlin and wavelet noise with their spectra's peaks near `frequency` (1/unit).

    Perlin's energy peaks near 0.5 cycles per cell and wavelet noise's band is
    [1/4, 1/2] cycles per cell, so their lattices are scaled to put those at `frequency`.
    """
    gabor = GaborNoise(frequency=frequency, bandwidth=1.0, impulses=16.0, seed=seed)
    if octaves > 1:
        gabor = Fractal(gabor, octaves=octaves)
    perlin = PerlinNoise(frequency=2.0 * frequency, seed=seed, octaves=octaves)
    wavelet = WaveletNoise(
        frequency=frequency / 0.375, seed=seed, tile_size=tile_size, octaves=octaves
    )
    return {"gabor": gabor, "perlin": perlin, "wavelet": wavelet}


def noise_sigma(noise, mode: str) -> float:
    if isinstance(noise, GaborNoise):
        return math.sqrt(noise.variance(mode, truncated=True))
    if isinstance(noise, Fractal) and isinstance(noise.layers[0], GaborNoise):
        return math.sqrt(noise.variance(mode, truncated=True))
    return math.sqrt(noise.variance(mode))


def measure(cam: Camera, noises: dict, spp: int, mode: str = "solid", log=None):
    """Render every noise x {unfiltered, filtered} and its reference; band statistics.

    Returns
    -------
    rows : list of dict (noise, method, band, rmse, var, floor, var_ref, seconds)
    images : dict noise -> (reference, unfiltered, filtered), each (height_px, width)
    """
    p, fp = footprints(cam)
    bands = band_masks(cam)
    rows, images = [], {}
    shape = (cam.height_px, cam.width)
    for name, noise in noises.items():
        sigma = noise_sigma(noise, mode)
        t0 = time.perf_counter()
        ref, mc = reference(noise, cam, spp, mode)
        t_ref = time.perf_counter() - t0
        out = {}
        for method, footprint in (("unfiltered", None), ("filtered", fp)):
            t0 = time.perf_counter()
            out[method] = evaluate(noise, p, footprint, mode)
            dt = time.perf_counter() - t0
            for band in BANDS:
                st = band_stats(out[method], ref, mc, sigma, bands[band])
                rows.append(dict(noise=name, method=method, band=band, seconds=dt, **st))
        if log:
            log(f"{name}: reference {spp} spp in {t_ref:.1f} s")
        planes = (ref, out["unfiltered"], out["filtered"])
        images[name] = tuple(a.reshape(shape) / sigma for a in planes)
    return rows, images


def band_ranges(cam: Camera, frequency: float) -> dict[str, tuple[float, float, float]]:
    """Per band: nearest and farthest hit distance, median noise cycles per pixel."""
    p, fp = footprints(cam)
    dist = np.linalg.norm(p - np.array([0.0, cam.height, 0.0]), axis=1)
    cycles = 2.0 * np.linalg.norm(fp, axis=1).max(axis=1) * frequency
    out = {}
    for band, mask in band_masks(cam).items():
        out[band] = (
            float(dist[mask].min()),
            float(dist[mask].max()),
            float(np.median(cycles[mask])),
        )
    return out


def format_table(rows, ranges) -> str:
    """The band ranges, then one line per noise x method x band."""
    label = {"gabor": "filtered", "perlin": "clamped", "wavelet": "clamped"}
    lines = ["band  distance     cycles/px  ref var: " + " ".join(label), ""]
    for b in BANDS:
        ref_var = [r["var_ref"] for r in rows if r["band"] == b and r["method"] == "filtered"]
        lines[-1:] = [
            f"{b:<5} {ranges[b][0]:5.2f}-{ranges[b][1]:<7.2f} {ranges[b][2]:8.3g}   "
            + " ".join(f"{v:.3g}" for v in ref_var),
            "",
        ]
    lines.append(f"{'noise':<8} {'method':<10} {'band':<5} {'rmse':>6} {'var':>7} {'floor':>6}")
    for r in rows:
        method = label.get(r["noise"], "filtered") if r["method"] == "filtered" else "unfiltered"
        lines.append(
            f"{r['noise']:<8} {method:<10} {r['band']:<5} {r['rmse']:6.3f} {r['var']:7.3f} "
            f"{r['floor']:6.3f}"
        )
    return "\n".join(lines)


def write_png(path: str, images: dict, gap: int = 4) -> None:
    """Rows: noises; columns: reference, unfiltered, clamped/filtered; grey = 0.5 + v / 5."""
    import OpenImageIO as oiio

    tiles = []
    for ref, unf, filt in images.values():
        row = []
        for img in (ref, unf, filt):
            row.append(np.clip(0.5 + img / 5.0, 0.0, 1.0))
            row.append(np.ones((img.shape[0], gap)))
        tiles.append(np.concatenate(row[:-1], axis=1))
        tiles.append(np.ones((gap, tiles[-1].shape[1])))
    canvas = (np.concatenate(tiles[:-1], axis=0) * 255.0 + 0.5).astype(np.uint8)
    h, w = canvas.shape
    pathlib.Path(path).parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        tmp_path = os.path.join(tmp, "aliasing.png")
        out = oiio.ImageOutput.create(tmp_path)
        if out is None or not out.open(tmp_path, oiio.ImageSpec(w, h, 1, "uint8")):
            raise RuntimeError(f"OpenImageIO cannot write {tmp_path}: {oiio.geterror()}")
        out.write_image(np.ascontiguousarray(canvas[:, :, None]))  # (h, w, channels)
        out.close()
        pathlib.Path(path).write_bytes(pathlib.Path(tmp_path).read_bytes())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--width", type=int, default=256)
    ap.add_argument("--height", type=int, default=128)
    ap.add_argument("--spp", type=int, default=64, help="reference samples per pixel")
    ap.add_argument("--frequency", type=float, default=4.0, help="noise cycles per unit")
    ap.add_argument("--octaves", type=int, default=1)
    ap.add_argument("--mode", choices=("solid", "surface"), default="solid")
    ap.add_argument("--tile-size", type=int, default=64)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--png", default=None, help="write the images side by side here")
    args = ap.parse_args(argv)
    from warp_kernels import _runtime, gabor, perlin, wavelet

    dev = _runtime.resolve_device(None)
    for module in (gabor, perlin, wavelet):
        module.load(dev)
    cam = Camera(width=args.width, height_px=args.height)
    noises = make_noises(args.frequency, args.octaves, args.seed, args.tile_size)
    t0 = time.perf_counter()
    rows, images = measure(cam, noises, args.spp, args.mode, log=print)
    print(
        f"{args.width}x{args.height}, reference {args.spp} spp, frequency {args.frequency}, "
        f"octaves {args.octaves}, mode {args.mode}, device {dev}, "
        f"{time.perf_counter() - t0:.1f} s"
    )
    print(format_table(rows, band_ranges(cam, args.frequency)))
    if args.png:
        write_png(args.png, images)
        print(f"wrote {args.png}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""A pipeline tool's view: noise values at a mesh's vertices, written back as an attribute.

    python vertex_values.py mesh.obj values.npy --frequency 6 [--url http://host:8000]

Reads a mesh with trimesh when it is installed (else sends the file as it is), asks the
service for the filtered noise at every vertex (footprint: half the mean edge length, so
detail finer than the mesh is averaged rather than aliased), and saves (V,) float32
values. With --points it queries raw points instead: the same numbers, evaluated on
whatever positions the tool has (here the vertices), shipped as .npy automatically.
"""

from __future__ import annotations

import argparse

import numpy as np
from gabortex_client import Client, GabortexError, Noise


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mesh")
    ap.add_argument("output", help=".npy file of per-vertex values")
    ap.add_argument("--url", default=None, help="default $GABORTEX_URL or 127.0.0.1:8000")
    ap.add_argument("--frequency", type=float, default=6.0)
    ap.add_argument("--points", action="store_true", help="query points, not the mesh")
    args = ap.parse_args()
    noise = Noise(frequency=args.frequency, spectrum="isotropic", seed=7)
    with Client(args.url) as gt:
        try:
            if args.points:
                import trimesh

                vertices = np.asarray(trimesh.load(args.mesh, process=False).vertices)
                values = gt.points(vertices, noise, mode="solid")
            else:
                values = gt.vertices(args.mesh, noise, mode="surface", footprint="edges")
        except GabortexError as err:
            print(f"service refused: {err} (field {err.field})")
            return 1
    np.save(args.output, values)
    print(f"{len(values)} values, mean {values.mean():+.4f}, std {values.std():.4f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""`gabortex points` and `gabortex vertices`: noise values at points and mesh vertices."""

from __future__ import annotations

from typing import Any

from .._base import MeshAnswer
from .._client import Client
from .._models import Content
from .files import check_mesh, ext_of, read_array, saved, write_values
from .options import MESH_HELP, AddCommand, Args, UsageError, mesh_up, noise_from, noise_output


def register(command: AddCommand) -> None:
    p = command("points", "noise values at points from an .npy (or .txt/.csv) file")
    p.add_argument("input", help="(N, 3) points [(N, 2) planar]: .npy, .txt or .csv")
    p.add_argument("-o", "--output", help=".npy, .txt or .csv (default: JSON on stdout)")
    p.add_argument("--mode", choices=("solid", "surface", "planar"), default="solid")
    p.add_argument("--normals", help="(N, 3) normals file (surface mode)")
    p.add_argument("--footprint", help="(N, 3|2, 2) footprints file")
    p.add_argument("--transport", choices=("auto", "json", "npy"), default="auto")
    noise_output(p)
    p.set_defaults(run=points)

    p = command("vertices", "noise at a mesh's vertices: values, or the mesh coloured")
    p.add_argument("mesh", help=MESH_HELP)
    mesh_up(p)
    p.add_argument(
        "-o",
        "--output",
        required=True,
        help=".ply/.glb/.usdz/.usda: the mesh with colours; .npy/.txt/.csv: values",
    )
    p.add_argument("--mode", choices=("surface", "solid"), default="surface")
    p.add_argument("--footprint", help="filter radius (object space) or 'edges'")
    noise_output(p)
    p.set_defaults(run=vertices)


def points(gt: Client, args: Args) -> dict[str, Any]:
    pts = read_array(args.input, "input")
    normals = read_array(args.normals, "normals") if args.normals else None
    footprint = read_array(args.footprint, "footprint") if args.footprint else None
    values = gt.points(
        pts,
        noise_from(args),
        mode=args.mode,
        normals=normals,
        footprint=footprint,
        transport=args.transport,
        output=args.noise_output,
    )
    if args.output is None:
        return {"values": values.tolist(), "count": len(values)}
    write_values(args.output, values)
    return {
        "output": args.output,
        "count": len(values),
        "mean": float(values.mean()) if len(values) else None,
    }


def vertices(gt: Client, args: Args) -> dict[str, Any]:
    ext = ext_of(args.output)
    answers: dict[str, MeshAnswer] = {
        ".ply": "ply", ".glb": "glb", ".usdz": "usdz", ".usda": "usda"
    }  # fmt: skip
    answer = answers.get(ext, "values")
    if answer == "values" and ext not in (".npy", ".txt", ".csv"):
        raise UsageError(f"-o {args.output}: use .ply, .glb, .usdz, .usda, .npy, .txt or .csv")
    footprint = args.footprint
    if footprint is not None and footprint != "edges":
        try:
            footprint = float(footprint)
        except ValueError:
            raise UsageError("--footprint: a radius or 'edges'") from None
    result = gt.vertices(
        check_mesh(args.mesh, gt),
        noise_from(args),
        mode=args.mode,
        footprint=footprint,
        output=args.noise_output,
        format=answer,
        up=args.mesh_up,
    )
    if isinstance(result, Content):
        return saved(args.output, result)
    write_values(args.output, result)
    return {"output": args.output, "count": len(result)}

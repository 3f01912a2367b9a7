"""`gabortex`: the command line of the gabortex service.

    gabortex render bunny.obj -o bunny.png --frequency 8 --spectrum anisotropic --direction 1,0,0
    gabortex bake bunny.obj -o bunny.glb --resolution 1024 --normal-map 0.02
    gabortex points pts.npy -o values.npy --mode solid
    gabortex points pts.npy -o grad.npy --noise-output gradient
    gabortex vertices mesh.ply -o colored.ply --noise-output phase
    gabortex texture -o tile.png --tileable
    gabortex texture -o normals.png --noise-output normal --strength 0.05
    gabortex spectrum -o spectrum.png --spectrum band
    gabortex info

Output formats follow the output file's extension. Jobs show a progress bar on stderr
(rich when installed, else plain text); `--json` prints one JSON object on stdout for
scripts, errors included. Exit codes: 0 done, 2 usage (bad arguments, unreadable input
files), 3 the service refused the request (a 4xx problem, also a job that failed on its
input), 4 the service failed or could not be reached (5xx, connection, timeout), 1
anything else (e.g. the output file could not be written), 130 interrupted (a running
job is cancelled).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Sequence

import numpy as np

from . import __version__
from ._client import DEFAULT_URL, Client
from ._exceptions import ClientError, GabortexError
from ._models import Camera, Job, Noise, Transform

EXIT_OK, EXIT_FAILURE, EXIT_USAGE, EXIT_CLIENT, EXIT_SERVER, EXIT_INTERRUPTED = 0, 1, 2, 3, 4, 130

IMAGE_EXT = {
    ".png": "png",
    ".jpg": "jpeg",
    ".jpeg": "jpeg",
    ".exr": "exr",
    ".tif": "tiff",
    ".tiff": "tiff",
}


class UsageError(Exception):
    """A bad argument or input file: exit code 2."""


# -- argument types --------------------------------------------------------------------------


def floats(n: int | tuple[int, ...]):
    """An argparse type for 'a,b,c' with n numbers (or one of several counts)."""
    counts = (n,) if isinstance(n, int) else n

    def parse(text: str) -> list[float]:
        try:
            values = [float(x) for x in text.replace(" ", "").split(",") if x]
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected numbers a,b,..., got {text!r}") from None
        if len(values) not in counts:
            want = " or ".join(map(str, counts))
            raise argparse.ArgumentTypeError(f"expected {want} comma-separated numbers")
        return values

    return parse


def json_arg(text: str):
    """JSON inline, or @file to read it from a file."""
    try:
        if text.startswith("@"):
            with open(text[1:]) as f:
                return json.load(f)
        return json.loads(text)
    except (OSError, ValueError) as exc:
        raise argparse.ArgumentTypeError(f"not JSON ({exc})") from None


def colormap_arg(text: str):
    """'x:r,g,b;x:r,g,b...' colour stops, or JSON (a stops list or a colormap object)."""
    if text.lstrip().startswith(("{", "[", "@")):
        return json_arg(text)
    stops = []
    for item in filter(None, text.split(";")):
        x, sep, rgb = item.partition(":")
        if not sep:
            raise argparse.ArgumentTypeError("expected stops x:r,g,b;x:r,g,b or JSON")
        try:
            stops.append({"x": float(x), "color": floats(3)(rgb)})
        except ValueError:
            raise argparse.ArgumentTypeError(f"bad stop {item!r}") from None
    return stops


def size_arg(text: str) -> tuple[int, int]:
    w, sep, h = text.lower().partition("x")
    try:
        return (int(w), int(h if sep else w))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT, got {text!r}") from None


# -- the parser ------------------------------------------------------------------------------


def _common(parser: argparse.ArgumentParser, top: bool) -> None:
    """Connection and output options, accepted before or after the command."""

    def default(value):  # a command's copy must not override what came before the command
        return value if top else argparse.SUPPRESS

    g = parser.add_argument_group("connection and output")
    g.add_argument(
        "--url",
        help=f"service URL (default $GABORTEX_URL, else {DEFAULT_URL})",
        default=default(None),
    )
    g.add_argument(
        "--api-key",
        help="bearer token (default $GABORTEX_API_KEY)",
        default=default(None),
    )
    g.add_argument(
        "--timeout",
        type=float,
        help="seconds per request (default 120)",
        default=default(120.0),
    )
    g.add_argument(
        "--retries",
        type=int,
        help="attempts in all on 429/503/refused connections (default 4)",
        default=default(4),
    )
    g.add_argument(
        "--json",
        action="store_true",
        help="print one JSON object on stdout",
        default=default(False),
    )
    g.add_argument(
        "-q",
        "--quiet",
        action="store_true",
        help="no progress bar",
        default=default(False),
    )


def _noise_options(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("noise (left out: the service's defaults)")
    g.add_argument(
        "--noise",
        type=json_arg,
        metavar="JSON|@FILE",
        help="noise parameters as JSON; the options below override its fields",
    )
    g.add_argument("--type", choices=("gabor", "perlin", "wavelet"))
    g.add_argument("--frequency", type=float, help="F0, cycles per unit")
    g.add_argument("--bandwidth", type=float, help="kernel bandwidth, octaves")
    g.add_argument("--impulses", type=float, help="expected impulses per kernel support")
    g.add_argument("--spectrum", choices=("isotropic", "anisotropic", "hybrid", "band", "spread"))
    g.add_argument("--direction", type=floats(3), metavar="X,Y,Z")
    g.add_argument("--angle", type=float, help="cone half-angle of 'spread', radians")
    g.add_argument("--truncation", type=float)
    g.add_argument("--seed", type=int)
    g.add_argument("--period", type=floats((1, 2, 3)), metavar="P[,P,P]")
    g.add_argument("--band", type=float)
    g.add_argument("--tile-size", type=int)
    g.add_argument("--octaves", type=int)
    g.add_argument("--lacunarity", type=float)
    g.add_argument("--gain", type=float)
    g.add_argument("--no-filter", action="store_true", help="point samples, no footprint")
    g.add_argument("--scale", type=floats((1, 3)), metavar="S[,S,S]", help="transform scale")
    g.add_argument("--offset", type=floats(3), metavar="X,Y,Z", help="transform offset")


def _job_options(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("jobs")
    g.add_argument("--async", dest="as_job", action="store_true", help="always run as a job")
    g.add_argument(
        "--no-wait",
        action="store_true",
        help="print the job id and return at once (with --async or a large request)",
    )


MESH_HELP = "OBJ, PLY, STL, OFF, GLB or glTF"
OUTPUTS = ("value", "quadrature", "phase", "intensity", "sine", "square", "sawtooth", "gradient")


def _noise_output(parser: argparse.ArgumentParser, extra: tuple[str, ...] = ()) -> None:
    parser.add_argument(
        "--noise-output",
        choices=OUTPUTS + extra,
        help="what to evaluate (the request's `output`; default value): phasor outputs "
        "of the complex noise, or its gradient; `gabortex info` lists each noise type's",
    )


def _mesh_up(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--mesh-up",
        choices=("+x", "-x", "+y", "-y", "+z", "-z"),
        help="the file's up axis (default: the format's, +z for PLY and STL, else +y)",
    )


def join_negative_values(parser: argparse.ArgumentParser, argv: Sequence[str]) -> list[str]:
    """argv with `--opt -5,0,1` written as `--opt=-5,0,1`.

    argparse takes any word that starts with '-' (and is not a plain negative number) for
    an option, so `--position -5,0,1`, `--colormap '-1:0,0,0;1:1,1,1'` or `--mesh-up -z`
    would be usage errors. A word after an option that takes a value, which starts with '-'
    and is not itself an option of this command line, is that option's value.
    """
    takes_value, options = set(), set()
    stack = [parser]
    while stack:
        p = stack.pop()
        for action in p._actions:
            options.update(action.option_strings)
            if action.option_strings and action.nargs is None and action.const is None:
                takes_value.update(action.option_strings)
            if isinstance(action, argparse._SubParsersAction):
                stack.extend(action.choices.values())
    out: list[str] = []
    words = list(argv)
    i = 0
    while i < len(words):
        word = words[i]
        nxt = words[i + 1] if i + 1 < len(words) else None
        if (
            word in takes_value
            and nxt is not None
            and nxt.startswith("-")
            and nxt != "-"
            and nxt.split("=", 1)[0] not in options
        ):
            out.append(f"{word}={nxt}")
            i += 2
            continue
        out.append(word)
        i += 1
    return out


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="gabortex",
        description="Filtered Gabor noise from a gabortex service.",
        epilog="Exit codes: 0 ok, 2 usage, 3 request refused (4xx), 4 service failed or "
        "unreachable (5xx, connection, failed job), 1 other.",
    )
    parser.add_argument("--version", action="version", version=f"gabortex {__version__}")
    _common(parser, top=True)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def command(name: str, help: str, noise: bool = True) -> argparse.ArgumentParser:
        p = sub.add_parser(name, help=help, description=help)
        _common(p, top=False)
        if noise:
            _noise_options(p)
        return p

    p = command("points", "noise values at points from an .npy (or .txt/.csv) file")
    p.add_argument("input", help="(N, 3) points [(N, 2) planar]: .npy, .txt or .csv")
    p.add_argument("-o", "--output", help=".npy, .txt or .csv (default: JSON on stdout)")
    p.add_argument("--mode", choices=("solid", "surface", "planar"), default="solid")
    p.add_argument("--normals", help="(N, 3) normals file (surface mode)")
    p.add_argument("--footprint", help="(N, 3|2, 2) footprints file")
    p.add_argument("--transport", choices=("auto", "json", "npy"), default="auto")
    _noise_output(p)

    p = command("vertices", "noise at a mesh's vertices: values, or the mesh coloured")
    p.add_argument("mesh", help=MESH_HELP)
    _mesh_up(p)
    p.add_argument(
        "-o",
        "--output",
        required=True,
        help=".ply/.glb: the mesh with colours; .npy/.txt/.csv: values",
    )
    p.add_argument("--mode", choices=("surface", "solid"), default="surface")
    p.add_argument("--footprint", help="filter radius (object space) or 'edges'")
    _noise_output(p)

    p = command("texture", "a planar noise image (PNG, EXR, TIFF)")
    p.add_argument("-o", "--output", required=True, help="image file; the extension decides")
    p.add_argument("--size", type=size_arg, metavar="WxH", help="pixels (default 256x256)")
    p.add_argument("--extent", type=floats(4), metavar="U0,V0,U1,V1")
    p.add_argument("--tileable", action="store_true")
    p.add_argument("--bit-depth", type=int, choices=(8, 16))
    _noise_output(p, ("normal",))
    p.add_argument("--strength", type=float, help="normal maps: the height scale s of s * value")

    p = command("spectrum", "the analytic power spectrum and variance")
    p.add_argument("-o", "--output", help=".png (log image), .npy (power grid) or .json")
    p.add_argument("--mode", choices=("planar", "solid"))
    p.add_argument("--size", type=int, help="grid points per side")
    p.add_argument("--max-frequency", type=float)
    p.add_argument("--dynamic-range", type=float, help="PNG decades shown")

    p = command("render", "an image of a mesh wearing the noise")
    p.add_argument("mesh", help=MESH_HELP)
    _mesh_up(p)
    p.add_argument("-o", "--output", required=True, help=".png, .jpg, .exr or .tiff")
    p.add_argument("--mode", choices=("surface", "solid", "uv"))
    p.add_argument("--size", type=size_arg, metavar="WxH", help="image size (default 512x512)")
    p.add_argument("--position", type=floats(3), metavar="X,Y,Z", help="eye (default: framed)")
    p.add_argument("--look-at", type=floats(3), metavar="X,Y,Z")
    p.add_argument("--up", type=floats(3), metavar="X,Y,Z")
    p.add_argument("--fov", type=float, help="vertical field of view, degrees")
    p.add_argument("--spp", type=int, help="samples per pixel")
    p.add_argument("--colormap", type=colormap_arg, metavar="X:R,G,B;...|JSON")
    p.add_argument("--colormap-scale", type=float, help="stops x in units of this many sigma")
    p.add_argument("--light", type=floats(3), metavar="X,Y,Z", help="towards the light")
    p.add_argument("--intensity", type=float)
    p.add_argument("--ambient", type=float)
    p.add_argument("--background", type=floats(3), metavar="R,G,B")
    p.add_argument("--quality", type=int, help="JPEG quality")
    p.add_argument(
        "--bump", type=float, metavar="S", help="bump-map the shading: height S x noise value"
    )
    _job_options(p)

    p = command("bake", "a texture in a mesh's UV space, or the mesh as GLB wearing it")
    p.add_argument("mesh", help=MESH_HELP)
    _mesh_up(p)
    p.add_argument("-o", "--output", required=True, help=".png, .exr, .tiff or .glb")
    p.add_argument("--mode", choices=("solid", "surface"))
    p.add_argument("--resolution", type=int)
    p.add_argument("--padding", type=int, help="texels of dilation across UV seams")
    p.add_argument("--bit-depth", type=int, choices=(8, 16))
    p.add_argument(
        "--normal-map",
        type=float,
        metavar="S",
        help="also bake a tangent-space normal map of height S x noise value (GLB: its "
        "normalTexture)",
    )
    p.add_argument(
        "--map",
        choices=("noise", "normal"),
        help="the map a .png/.exr/.tiff holds (normal needs --normal-map)",
    )
    _job_options(p)

    command("info", "the service's version, device, limits and formats", noise=False)
    command("health", "whether the service is alive and ready (exit 4 if not)", noise=False)

    p = command("job", "a job: its state, its result, or cancel it", noise=False)
    p.add_argument("action", choices=("show", "wait", "result", "cancel"))
    p.add_argument("id")
    p.add_argument("-o", "--output", help="where the result goes (wait, result)")
    return parser


# -- building requests -----------------------------------------------------------------------


def noise_from(args) -> dict:
    """The noise dict: --noise JSON, overridden by the single options."""
    base = args.noise if args.noise is not None else {}
    if not isinstance(base, dict):
        raise UsageError("--noise: expected a JSON object")
    period = args.period[0] if args.period and len(args.period) == 1 else args.period
    scale = args.scale[0] if args.scale and len(args.scale) == 1 else args.scale
    noise = Noise(
        type=args.type,
        frequency=args.frequency,
        bandwidth=args.bandwidth,
        impulses=args.impulses,
        spectrum=args.spectrum,
        direction=args.direction,
        angle=args.angle,
        truncation=args.truncation,
        seed=args.seed,
        period=period,
        band=args.band,
        tile_size=args.tile_size,
        octaves=args.octaves,
        lacunarity=args.lacunarity,
        gain=args.gain,
        filter=False if args.no_filter else None,
        transform=Transform(scale=scale, offset=args.offset) if scale or args.offset else None,
    )
    return {**base, **noise.to_dict()}


def read_array(path: str, what: str) -> np.ndarray:
    try:
        if path.endswith(".npy"):
            return np.load(path, allow_pickle=False)
        delimiter = "," if path.endswith(".csv") else None
        return np.loadtxt(path, delimiter=delimiter, ndmin=2)
    except (OSError, ValueError) as exc:
        raise UsageError(f"{what}: cannot read {path} ({exc})") from exc


def write_values(path: str, values: np.ndarray) -> None:
    if path.endswith(".npy"):
        np.save(path, values)
    else:
        np.savetxt(path, values, delimiter="," if path.endswith(".csv") else " ")


def ext_of(path: str) -> str:
    return os.path.splitext(path)[1].lower()


def image_format(path: str, allowed: Sequence[str]) -> str:
    fmt = IMAGE_EXT.get(ext_of(path))
    if fmt not in allowed:
        raise UsageError(f"-o {path}: use one of {', '.join('.' + a for a in allowed)}")
    return fmt


def check_mesh(path: str) -> str:
    if not os.path.isfile(path):
        raise UsageError(f"mesh: no such file {path}")
    return path


def write_bytes(path: str, data: bytes) -> None:
    with open(path, "wb") as f:
        f.write(data)


# -- progress --------------------------------------------------------------------------------


class ProgressBar:
    """Job progress on stderr: rich when installed and stderr is a terminal, else a plain
    bar redrawn in place (a terminal) or one line per 10 % (a log)."""

    def __init__(self, label: str, enabled: bool = True, stream=None):
        self.label = label
        self.enabled = enabled
        self.stream = stream or sys.stderr
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self._rich = None
        self._task = None
        self._shown = -1

    def __call__(self, job: Job) -> None:
        if not self.enabled:
            return
        frac = job.progress
        if self.tty and self._rich is None:
            try:
                from rich.console import Console
                from rich.progress import Progress

                self._rich = Progress(console=Console(file=self.stream))
                self._rich.start()
                self._task = self._rich.add_task(f"{self.label} {job.id}", total=1.0)
            except ImportError:
                self._rich = False
        if self._rich:
            self._rich.update(
                self._task, completed=frac or 0.0, description=f"{self.label} {job.id} {job.state}"
            )
            return
        pct = -1 if frac is None else int(frac * 100)
        counts = f" {job.done}/{job.total}" if job.total else ""
        if self.tty:
            filled = 0 if frac is None else int(frac * 30)
            self.stream.write(
                f"\r{self.label} [{'#' * filled}{'.' * (30 - filled)}] "
                f"{max(pct, 0):3d}%{counts} {job.state:<9}"
            )
            if job.finished:
                self.stream.write("\n")
        elif job.finished or pct >= self._shown + 10 or (pct < 0 and self._shown < 0):
            shown = "?" if pct < 0 else f"{pct}%"
            self.stream.write(f"{self.label} {job.id}: {job.state} {shown}{counts}\n")
            self._shown = max(pct, 0) if not job.finished else 100
        self.stream.flush()

    def close(self) -> None:
        if self._rich:
            self._rich.stop()


# -- commands --------------------------------------------------------------------------------


def cmd_points(gt: Client, args) -> dict:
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


def cmd_vertices(gt: Client, args) -> dict:
    ext = ext_of(args.output)
    answer = {".ply": "ply", ".glb": "glb"}.get(ext, "values")
    if answer == "values" and ext not in (".npy", ".txt", ".csv"):
        raise UsageError(f"-o {args.output}: use .ply, .glb, .npy, .txt or .csv")
    footprint = args.footprint
    if footprint is not None and footprint != "edges":
        try:
            footprint = float(footprint)
        except ValueError:
            raise UsageError("--footprint: a radius or 'edges'") from None
    result = gt.vertices(
        check_mesh(args.mesh),
        noise_from(args),
        mode=args.mode,
        footprint=footprint,
        output=args.noise_output,
        format=answer,
        up=args.mesh_up,
    )
    if answer == "values":
        write_values(args.output, result)
        return {"output": args.output, "count": len(result)}
    write_bytes(args.output, result)
    return {"output": args.output, "bytes": len(result), "media_type": result.media_type}


def cmd_texture(gt: Client, args) -> dict:
    fmt = image_format(args.output, ("png", "exr", "tiff"))
    w, h = args.size or (None, None)
    img = gt.texture(
        noise_from(args),
        width=w,
        height=h,
        extent=args.extent,
        tileable=args.tileable or None,
        format=fmt,
        bit_depth=args.bit_depth,
        output=args.noise_output,
        strength=args.strength,
    )
    write_bytes(args.output, img)
    return {"output": args.output, "bytes": len(img), "media_type": img.media_type}


def cmd_spectrum(gt: Client, args) -> dict:
    ext = ext_of(args.output) if args.output else None
    if ext not in (None, ".png", ".npy", ".json"):
        raise UsageError(f"-o {args.output}: use .png, .npy or .json")
    result = gt.spectrum(
        noise_from(args),
        mode=args.mode,
        size=args.size,
        max_frequency=args.max_frequency,
        format="png" if ext == ".png" else None,
        dynamic_range=args.dynamic_range,
    )
    out = {"variance": result.variance, "variance_truncated": result.variance_truncated}
    if ext == ".png":
        write_bytes(args.output, result.image)
    elif ext == ".npy":
        np.save(args.output, result.power)
    elif ext == ".json":
        with open(args.output, "w") as f:
            json.dump(
                {"frequencies": result.frequencies.tolist(), "power": result.power.tolist(), **out},
                f,
            )
    if args.output:
        out["output"] = args.output
    else:
        peak = np.unravel_index(np.argmax(result.power), result.power.shape)
        out["peak"] = [float(result.frequencies[peak[1]]), float(result.frequencies[peak[0]])]
    return out


def _follow(gt: Client, args, label: str, submit) -> tuple[bytes | None, dict]:
    """Submit a render or bake without waiting; follow a job with a bar (cancel on ^C)."""
    result = submit(wait=False)
    if not isinstance(result, Job):
        return result, {}
    job = result
    if args.no_wait:
        return None, {"job": job.id, "state": job.state}
    bar = ProgressBar(label, enabled=not args.quiet)
    try:
        data = gt.wait(job, progress=bar)
    except KeyboardInterrupt:
        try:
            gt.cancel_job(job)
        except GabortexError:
            pass
        raise
    finally:
        bar.close()
    return data, {"job": job.id}


def _camera(args) -> Camera | None:
    w, h = args.size or (None, None)
    cam = Camera(
        position=args.position,
        look_at=args.look_at,
        up=args.up,
        fov_deg=args.fov,
        width=w,
        height=h,
    )
    return cam if cam.to_dict() else None


def cmd_render(gt: Client, args) -> dict:
    fmt = image_format(args.output, ("png", "jpeg", "exr", "tiff"))
    colormap = args.colormap
    if isinstance(colormap, list):
        colormap = {"stops": colormap}
    if args.colormap_scale is not None:
        colormap = {**(colormap or {}), "scale": args.colormap_scale}
    light = {
        k: v
        for k, v in (
            ("direction", args.light),
            ("intensity", args.intensity),
            ("ambient", args.ambient),
        )
        if v is not None
    } or None
    mesh, noise = check_mesh(args.mesh), noise_from(args)

    def submit(wait):
        return gt.render(
            mesh,
            noise,
            mode=args.mode,
            camera=_camera(args),
            spp=args.spp,
            colormap=colormap,
            light=light,
            background=args.background,
            format=fmt,
            quality=args.quality,
            up=args.mesh_up,
            bump=args.bump,
            as_job=args.as_job or None,
            wait=wait,
        )

    data, out = _follow(gt, args, "render", submit)
    if data is not None:
        write_bytes(args.output, data)
        out.update(output=args.output, bytes=len(data), media_type=data.media_type)
    return out


def cmd_bake(gt: Client, args) -> dict:
    glb = ext_of(args.output) == ".glb"
    fmt = None if glb else image_format(args.output, ("png", "exr", "tiff"))
    mesh, noise = check_mesh(args.mesh), noise_from(args)

    def submit(wait):
        return gt.bake(
            mesh,
            noise,
            mode=args.mode,
            resolution=args.resolution,
            padding=args.padding,
            format=fmt,
            bit_depth=args.bit_depth,
            up=args.mesh_up,
            normal_map=args.normal_map,
            map=args.map,
            glb=glb,
            as_job=args.as_job or None,
            wait=wait,
        )

    data, out = _follow(gt, args, "bake", submit)
    if data is not None:
        write_bytes(args.output, data)
        out.update(output=args.output, bytes=len(data), media_type=data.media_type)
    return out


def cmd_info(gt: Client, args) -> dict:
    return gt.info()


def cmd_health(gt: Client, args) -> dict:
    alive = gt.health()
    ready = gt.ready()
    out = {**alive, "ready": ready}
    if not ready:
        raise GabortexError(
            "the service is alive but not ready (kernels loading)", status=503, title="Not ready"
        )
    return out


def cmd_job(gt: Client, args) -> dict:
    if args.action == "show":
        return gt.job(args.id).raw
    if args.action == "cancel":
        state = gt.cancel_job(args.id)
        return {"job": args.id, "state": state.state if state else "cancelled"}
    if args.output is None:
        raise UsageError(f"job {args.action}: needs -o OUTPUT")
    if args.action == "wait":
        bar = ProgressBar("job", enabled=not args.quiet)
        try:
            data = gt.wait(args.id, progress=bar)
        finally:
            bar.close()
    else:
        data = gt.job_result(args.id)
    write_bytes(args.output, data)
    return {
        "job": args.id,
        "output": args.output,
        "bytes": len(data),
        "media_type": data.media_type,
    }


COMMANDS = {
    "points": cmd_points,
    "vertices": cmd_vertices,
    "texture": cmd_texture,
    "spectrum": cmd_spectrum,
    "render": cmd_render,
    "bake": cmd_bake,
    "info": cmd_info,
    "health": cmd_health,
    "job": cmd_job,
}


def _human(out: dict, command: str) -> str:
    if command in ("info", "job") or "values" in out:
        return json.dumps(out, indent=2)
    return "  ".join(f"{k}={v}" for k, v in out.items() if v is not None)


def main(argv: Sequence[str] | None = None, client: Client | None = None) -> int:
    """Run the command line; returns the exit code (the console script exits with it).

    `client` replaces the one built from --url (tests pass one on a mock transport).
    """
    parser = build_parser()
    try:
        words = sys.argv[1:] if argv is None else argv
        args = parser.parse_args(join_negative_values(parser, words))
    except SystemExit as exc:  # argparse: --help (0) or a usage error (2)
        return int(exc.code or 0)
    as_json = args.json
    try:
        if client is None:
            client = Client(
                args.url or os.environ.get("GABORTEX_URL") or DEFAULT_URL,
                timeout=args.timeout,
                retries=max(1, args.retries),
                api_key=args.api_key or os.environ.get("GABORTEX_API_KEY"),
            )
        with client:
            out = COMMANDS[args.command](client, args)
    except UsageError as exc:
        return _fail(
            as_json,
            EXIT_USAGE,
            {"title": "Usage error", "detail": str(exc)},
            f"gabortex: error: {exc}",
        )
    except (ValueError, TypeError) as exc:  # the client's own checks of arguments
        return _fail(
            as_json,
            EXIT_USAGE,
            {"title": "Usage error", "detail": str(exc)},
            f"gabortex: error: {exc}",
        )
    except GabortexError as exc:
        # a refused request, or a job that failed on its input (a 4xx problem): exit 3
        refused = isinstance(exc, ClientError) or (exc.status or 0) // 100 == 4
        code = EXIT_CLIENT if refused else EXIT_SERVER
        where = f" (field {exc.field})" if exc.field else ""
        return _fail(as_json, code, exc.to_dict(), f"gabortex: {exc}{where}")
    except OSError as exc:
        return _fail(
            as_json, EXIT_FAILURE, {"title": "I/O error", "detail": str(exc)}, f"gabortex: {exc}"
        )
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED
    if as_json:
        print(json.dumps(out))
    else:
        print(_human(out, args.command))
    return EXIT_OK


def _fail(as_json: bool, code: int, problem: dict, message: str) -> int:
    if as_json:
        print(json.dumps({"error": problem, "exit_code": code}))
    print(message, file=sys.stderr)
    return code

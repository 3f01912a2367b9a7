"""What the commands share: argument types, option groups, and the noise they build.

Options that many commands take (the noise fields, jobs, the mesh's up axis, the noise
output) are added here once; each command module adds its own options beside them.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from typing import Any, Protocol

from .._base import DEFAULT_URL
from .._models import Noise, Transform

MESH_HELP = "OBJ, PLY, STL, OFF, GLB or glTF file, or stored:ID (see `gabortex mesh`)"
OUTPUTS = ("value", "quadrature", "phase", "intensity", "sine", "square", "sawtooth", "gradient")
Args = argparse.Namespace
# the `Noise` fields whose options pass as they are (period, filter, transform are built)
NOISE_FIELDS = (
    "type frequency bandwidth impulses spectrum direction angle truncation seed band "
    "tile_size octaves lacunarity gain speed drift time loop shutter"
).split()


class UsageError(Exception):
    """A bad argument or input file: exit code 2."""


class AddCommand(Protocol):
    """Adds a command's parser (with the connection options, and the noise options
    unless `noise` is false); a command module's `register` gets one."""

    def __call__(self, name: str, help: str, noise: bool = True) -> argparse.ArgumentParser: ...


# -- argument types --------------------------------------------------------------------------


def floats(n: int | tuple[int, ...]) -> Callable[[str], list[float]]:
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


def json_arg(text: str) -> Any:
    """JSON inline, or @file to read it from a file."""
    try:
        if text.startswith("@"):
            with open(text[1:]) as f:
                return json.load(f)
        return json.loads(text)
    except (OSError, ValueError) as exc:
        raise argparse.ArgumentTypeError(f"not JSON ({exc})") from None


def colormap_arg(text: str) -> Any:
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


# -- option groups ---------------------------------------------------------------------------


def common_options(parser: argparse.ArgumentParser, top: bool) -> None:
    """Connection and output options, accepted before or after the command."""

    def default(value: Any) -> Any:  # a command's copy must not override what came before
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


def noise_options(parser: argparse.ArgumentParser) -> None:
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
    g.add_argument("--speed", type=float, help="Gabor noise: mean cycles per loop a phase turns")
    g.add_argument("--drift", type=floats(3), metavar="X,Y,Z", help="the pattern's velocity")
    g.add_argument("--time", type=float, help="the frame's time (left out: the still noise)")
    g.add_argument("--loop", type=float, help="the loop T: the noise at t + T is at t")
    g.add_argument("--shutter", type=float, help="motion blur over [t - s/2, t + s/2]")
    g.add_argument("--no-filter", action="store_true", help="point samples, no footprint")
    g.add_argument("--scale", type=floats((1, 3)), metavar="S[,S,S]", help="transform scale")
    g.add_argument("--offset", type=floats(3), metavar="X,Y,Z", help="transform offset")


def job_options(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("jobs")
    g.add_argument("--async", dest="as_job", action="store_true", help="always run as a job")
    g.add_argument(
        "--no-wait",
        action="store_true",
        help="print the job id and return at once (with --async or a large request)",
    )


def noise_output(parser: argparse.ArgumentParser, extra: tuple[str, ...] = ()) -> None:
    parser.add_argument(
        "--noise-output",
        choices=OUTPUTS + extra,
        help="what to evaluate (the request's `output`; default value): phasor outputs "
        "of the complex noise, or its gradient; `gabortex info` lists each noise type's",
    )


def mesh_up(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--mesh-up",
        choices=("+x", "-x", "+y", "-y", "+z", "-z"),
        help="the file's up axis (default: the format's, +z for PLY and STL, else +y)",
    )


# -- the noise -------------------------------------------------------------------------------


def noise_from(args: Args) -> dict[str, Any]:
    """The noise dict: --noise JSON, overridden by the single options."""
    base = args.noise if args.noise is not None else {}
    if not isinstance(base, dict):
        raise UsageError("--noise: expected a JSON object")
    period = args.period[0] if args.period and len(args.period) == 1 else args.period
    scale = args.scale[0] if args.scale and len(args.scale) == 1 else args.scale
    noise = Noise(
        period=period,
        filter=False if args.no_filter else None,
        transform=Transform(scale=scale, offset=args.offset) if scale or args.offset else None,
        **picked(args, *NOISE_FIELDS),
    )
    return {**base, **noise.to_dict()}


def picked(args: Args, *names: str) -> dict[str, Any]:
    """The options `names` as keyword arguments of the same names."""
    return {name: getattr(args, name) for name in names}

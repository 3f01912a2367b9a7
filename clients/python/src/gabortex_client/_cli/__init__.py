"""`gabortex`: the command line of the gabortex service (`main`, the console script).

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

One module per group of commands (`values`: points, vertices; `images`: texture,
spectrum; `meshes`: render, bake; `status`: info, health, job), beside what they share
(`options`, `files`, `progress`) and `main`, which builds the parser and runs a command.
"""

from .main import (
    EXIT_CLIENT,
    EXIT_FAILURE,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_SERVER,
    EXIT_USAGE,
    build_parser,
    join_negative_values,
    main,
)
from .options import OUTPUTS, UsageError, noise_from

__all__ = [
    "EXIT_CLIENT",
    "EXIT_FAILURE",
    "EXIT_INTERRUPTED",
    "EXIT_OK",
    "EXIT_SERVER",
    "EXIT_USAGE",
    "OUTPUTS",
    "UsageError",
    "build_parser",
    "join_negative_values",
    "main",
    "noise_from",
]

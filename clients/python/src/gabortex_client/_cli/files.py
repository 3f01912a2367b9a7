"""The command line's files: arrays and meshes read, results written, formats told by
extension."""

from __future__ import annotations

import os
import typing
from typing import Any

import numpy as np

from .._models import Content
from .options import UsageError

IMAGE_EXT = {
    ".png": "png",
    ".jpg": "jpeg",
    ".jpeg": "jpeg",
    ".exr": "exr",
    ".tif": "tiff",
    ".tiff": "tiff",
}


def read_array(path: str, what: str) -> np.ndarray:
    try:
        if path.endswith(".npy"):
            return np.asarray(np.load(path, allow_pickle=False))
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


def image_format(path: str, allowed: Any) -> Any:
    """The format named by `path`'s extension, one of the `allowed` Literal's."""
    allowed = typing.get_args(allowed)
    fmt = IMAGE_EXT.get(ext_of(path))
    if fmt is None or fmt not in allowed:
        raise UsageError(f"-o {path}: use one of {', '.join('.' + a for a in allowed)}")
    return fmt


STORED = "stored:"  # a mesh argument naming a mesh the service keeps (`gabortex mesh store`)


def check_mesh(path: str, gt: Any = None) -> Any:
    """The mesh a command sends: a file that exists, or `stored:ID` looked up on the
    service (so that an expired id is told before the request is built)."""
    if path.startswith(STORED) and gt is not None:
        return gt.stored_mesh(path[len(STORED) :])
    if not os.path.isfile(path):
        raise UsageError(f"mesh: no such file {path}")
    return path


def write_bytes(path: str, data: bytes) -> None:
    with open(path, "wb") as f:
        f.write(data)


def saved(path: str, data: Content) -> dict[str, Any]:
    """Write a result to `path`; what the command prints of it. A zip answer (a PNG MIP
    chain) is unpacked into the folder named by `path` without its extension."""
    if data.media_type == "application/zip":
        folder = os.path.splitext(path)[0]
        try:
            files = data.unpack(folder)
        except (OSError, ValueError) as exc:
            raise UsageError(f"-o {path}: cannot unpack into {folder} ({exc})") from exc
        return {"output": folder, "files": files, "bytes": len(data)}
    write_bytes(path, data)
    return {"output": path, "bytes": len(data), "media_type": data.media_type}

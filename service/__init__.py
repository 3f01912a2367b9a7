"""gabortex's HTTP service (FastAPI): noise at points and meshes, textures, spectra."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("gabortex")
except PackageNotFoundError:  # pragma: no cover - running from a bare checkout
    __version__ = "0.0.0"

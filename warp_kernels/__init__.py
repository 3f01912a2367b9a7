"""gabortex's noise core: filtered solid Gabor noise (Lagae & Drettakis 2011) in Warp."""

from . import analytic
from ._runtime import resolve_device
from .fractal import Fractal
from .gabor import MODES, GaborNoise
from .mapping import MappedNoise
from .noise import Noise
from .perlin import PerlinNoise
from .wavelet import WaveletNoise

__all__ = [
    "Fractal",
    "GaborNoise",
    "MODES",
    "MappedNoise",
    "Noise",
    "PerlinNoise",
    "WaveletNoise",
    "analytic",
    "resolve_device",
]

"""gabortex's noise core: filtered solid Gabor noise (Lagae & Drettakis 2011) in Warp."""

from . import analytic
from ._runtime import resolve_device
from .gabor import MODES, GaborNoise

__all__ = ["GaborNoise", "MODES", "analytic", "resolve_device"]

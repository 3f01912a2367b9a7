"""gabortex_client: a Python client and the `gabortex` command line for a gabortex service.

Filtered Gabor noise over HTTP without Warp: values at points and mesh vertices, planar
textures, analytic spectra, renders and UV bakes of meshes, long work as jobs::

    from gabortex_client import Client, Noise
    with Client("http://127.0.0.1:8000") as gt:
        values = gt.points(pts, noise=Noise(frequency=3.0), mode="solid")  # (N,) float32
        grad = gt.points(pts, noise=Noise(frequency=3.0), output="gradient")  # (N, 3)

Errors are `GabortexError`s carrying the service's problem details (`.status`, `.title`,
`.detail`, `.field`); see `gabortex_client._exceptions` for the tree.
"""

from ._base import DEFAULT_URL, Retry
from ._client import AsyncClient, Client
from ._exceptions import (
    AuthenticationError,
    ClientError,
    GabortexError,
    InvalidInputError,
    JobError,
    NotFoundError,
    PayloadTooLargeError,
    ProblemError,
    RateLimitedError,
    ServerError,
    TransportError,
    UnavailableError,
    UnsupportedMediaError,
)
from ._models import (
    Camera,
    Colormap,
    Content,
    Job,
    JobEvent,
    Light,
    Noise,
    NoiseDict,
    Output,
    SpectrumResult,
    StoredMesh,
    Transform,
)

__version__ = "0.1.0"

__all__ = [
    "DEFAULT_URL",
    "AsyncClient",
    "AuthenticationError",
    "Camera",
    "Client",
    "ClientError",
    "Colormap",
    "Content",
    "GabortexError",
    "InvalidInputError",
    "Job",
    "JobError",
    "JobEvent",
    "Light",
    "Noise",
    "NoiseDict",
    "NotFoundError",
    "Output",
    "PayloadTooLargeError",
    "ProblemError",
    "RateLimitedError",
    "Retry",
    "ServerError",
    "SpectrumResult",
    "StoredMesh",
    "Transform",
    "TransportError",
    "UnavailableError",
    "UnsupportedMediaError",
    "__version__",
]

import os
import pathlib

# Warp's kernel cache inside the checkout (ignored by git), also when pytest runs alone.
os.environ.setdefault(
    "WARP_CACHE_PATH", str(pathlib.Path(__file__).resolve().parents[1] / ".warp_cache")
)

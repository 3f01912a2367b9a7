"""gabortex's HTTP service (FastAPI)."""

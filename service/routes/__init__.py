"""One router per resource: noise (points, mesh), texture, spectrum, health."""

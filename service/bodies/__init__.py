"""Reading request bodies: JSON, points (JSON and npy), uploaded meshes."""

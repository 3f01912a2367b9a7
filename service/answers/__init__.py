"""Answers: encoding results as npy, JSON, images, meshes."""

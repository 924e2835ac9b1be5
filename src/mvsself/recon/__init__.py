"""Reconstruction primitives on arrays; the only package that imports Open3D."""

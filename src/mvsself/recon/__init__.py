"""Reconstruction primitives on arrays; the only package that imports Open3D."""

from mvsself.recon.filter import ConsistencyFilter
from mvsself.recon.surface import EmptyCloudError, PoissonSurface

__all__ = ["ConsistencyFilter", "EmptyCloudError", "PoissonSurface"]

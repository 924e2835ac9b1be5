"""Reconstruction primitives on arrays; the only package that uses Open3D (imported on first use)."""

from mvsself.recon.filter import ConsistencyFilter
from mvsself.recon.photo_check import PhotometricCheck
from mvsself.recon.registration import CropVolume, IcpResult, icp_point_to_point, similarity_transform, voxel_downsample
from mvsself.recon.shift import PhotometricShift, ShiftEstimate
from mvsself.recon.surface import EmptyCloudError, PoissonSurface

__all__ = [
    "ConsistencyFilter",
    "CropVolume",
    "EmptyCloudError",
    "IcpResult",
    "PhotometricCheck",
    "PhotometricShift",
    "PoissonSurface",
    "ShiftEstimate",
    "icp_point_to_point",
    "similarity_transform",
    "voxel_downsample",
]

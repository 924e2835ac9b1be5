"""Readers and writers of the MVSNet / DTU file formats, validated at the edge."""

from mvsself.io.atomic import LockBusyError, atomic_path, atomic_write, exclusive_lock
from mvsself.io.cameras import read_cam_file, write_cam_file
from mvsself.io.colmap import ColmapCamera, ColmapImage, ColmapModel, ColmapPoint, read_colmap_model
from mvsself.io.dtu_gt import ObsMask, read_obs_mask, read_plane, write_obs_mask, write_plane
from mvsself.io.errors import MVSFormatError
from mvsself.io.images import image_size, read_image, read_mask, write_image
from mvsself.io.pairs import Pairs, check_pair_views, read_pair_file, write_pair_file
from mvsself.io.pfm import read_pfm, write_pfm
from mvsself.io.ply import PointCloud, ply_vertex_count, read_ply, write_ply

__all__ = [
    "ColmapCamera",
    "ColmapImage",
    "ColmapModel",
    "ColmapPoint",
    "LockBusyError",
    "MVSFormatError",
    "ObsMask",
    "Pairs",
    "PointCloud",
    "atomic_path",
    "atomic_write",
    "check_pair_views",
    "exclusive_lock",
    "image_size",
    "ply_vertex_count",
    "read_cam_file",
    "read_colmap_model",
    "read_image",
    "read_mask",
    "read_obs_mask",
    "read_pair_file",
    "read_pfm",
    "read_plane",
    "read_ply",
    "write_cam_file",
    "write_image",
    "write_obs_mask",
    "write_pair_file",
    "write_pfm",
    "write_plane",
    "write_ply",
]

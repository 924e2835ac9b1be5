"""Depth maps -> one world-space point cloud with colours and camera-oriented normals.

``P = R^T (D(x) K^-1 [u, v, 1] - t)`` for every kept pixel (paper eq. 6), conventions of
:mod:`mvsself.geometry.cameras`. Normals come from the ``knn`` nearest fused points (PCA, Open3D)
and are flipped to face the camera that saw each point, which Screened Poisson needs.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
import torch

from mvsself.geometry.cameras import camera_centers, invert_rigid, transform_points, unproject
from mvsself.io.ply import PointCloud
from mvsself.recon.open3d_lazy import o3d


@dataclass
class ViewPoints:
    """The kept pixels of one view in world coordinates."""

    points: np.ndarray  # (N, 3) float64
    colors: np.ndarray  # (N, 3) uint8
    camera_center: np.ndarray  # (3,)


def view_points(
    depth: np.ndarray, mask: np.ndarray, K: np.ndarray, cam_T_world: np.ndarray, image: np.ndarray | None = None
) -> ViewPoints:
    """Back-project ``depth`` ``(H, W)`` where ``mask`` and depth > 0; colours from ``image`` ``(H, W, 3)``, [0, 1]."""
    keep = mask & (depth > 0)
    points_cam = unproject(torch.from_numpy(depth.astype(np.float64)), torch.from_numpy(K.astype(np.float64)))
    world_T_cam = invert_rigid(torch.from_numpy(cam_T_world.astype(np.float64)))
    points = transform_points(world_T_cam, points_cam[torch.from_numpy(keep)]).numpy()
    if image is None:
        colors = np.full((len(points), 3), 128, np.uint8)
    else:
        if image.shape[:2] != depth.shape:
            raise ValueError(f"image {image.shape[:2]} and depth {depth.shape} differ in size")
        colors = (np.clip(image[keep], 0, 1) * 255 + 0.5).astype(np.uint8)
    center = camera_centers(torch.from_numpy(cam_T_world.astype(np.float64))).numpy()
    return ViewPoints(points, colors, center)


def fuse_points(views: Iterable[ViewPoints], knn: int = 20, voxel_size: float | None = None) -> PointCloud:
    """One cloud from every view's points, with normals facing the camera each point came from.

    ``voxel_size`` (scene units) averages points per voxel first, to bound the surface stage's time.
    """
    views = list(views)
    points = np.concatenate([v.points for v in views]) if views else np.zeros((0, 3))
    colors = np.concatenate([v.colors for v in views]) if views else np.zeros((0, 3), np.uint8)
    centers = np.concatenate([np.broadcast_to(v.camera_center, v.points.shape) for v in views]) if views else points
    if len(points) == 0:
        return PointCloud(points, colors, np.zeros((0, 3)))
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    pcd.colors = o3d.utility.Vector3dVector(colors / 255.0)
    # the viewing direction travels with the point through the voxel average
    pcd.normals = o3d.utility.Vector3dVector(centers - points)
    if voxel_size:
        pcd = pcd.voxel_down_sample(voxel_size)
    to_camera = np.asarray(pcd.normals).copy()
    if len(pcd.points) >= 3:
        pcd.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(min(knn, len(pcd.points))))
    normals = np.asarray(pcd.normals)
    flip = (normals * to_camera).sum(-1) < 0
    normals[flip] *= -1
    return PointCloud(
        np.asarray(pcd.points).copy(),
        (np.asarray(pcd.colors) * 255 + 0.5).astype(np.uint8),
        normals / np.linalg.norm(normals, axis=-1, keepdims=True).clip(1e-12),
    )

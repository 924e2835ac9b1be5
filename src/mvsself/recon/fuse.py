"""Depth maps -> one world-space point cloud with colours and camera-oriented normals.

``P = R^T (D(x) K^-1 [u, v, 1] - t)`` for every kept pixel (paper eq. 6), conventions of
:mod:`mvsself.geometry.cameras`. Normals come from the ``knn`` nearest fused points (PCA, Open3D)
and are flipped to face the camera that saw each point, which Screened Poisson needs.

With a voxel size the points are averaged per voxel as Open3D's ``voxel_down_sample`` does (the grid
starts half a voxel below the points' minimum; points, colours and viewing directions averaged), but
view by view (:func:`voxel_means`): the memory is one view's points and the voxels, not every point
of the scene, and the voxels come out in a fixed order (Open3D's follow a hash map's).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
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


Views = Iterable[ViewPoints] | Callable[[], Iterable[ViewPoints]]


def voxel_means(
    views: Callable[[], Iterable[ViewPoints]], voxel_size: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per occupied voxel (in ascending voxel order), the mean point ``(M, 3)``, mean colour ``(M, 3)`` in
    [0, 1] and mean direction to the cameras that saw its points ``(M, 3)``, from two passes over
    ``views()`` (the bounds, then the sums), holding one view's points at a time.

    Voxel ``floor((p - origin) / voxel_size)`` with ``origin`` = the points' minimum less half a voxel, as
    Open3D's ``voxel_down_sample``.
    """
    if not voxel_size > 0:
        raise ValueError(f"voxel_size must be positive, got {voxel_size}")
    low, high = np.full(3, np.inf), np.full(3, -np.inf)
    for view in views():
        if len(view.points):
            low, high = np.minimum(low, view.points.min(0)), np.maximum(high, view.points.max(0))
    if not np.isfinite(low).all():
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3))
    origin = low - voxel_size * 0.5
    shape = np.floor((high + voxel_size * 0.5 - origin) / voxel_size).astype(np.int64) + 1
    if float(np.prod(shape.astype(np.float64))) >= 2.0**62:
        raise ValueError(f"voxel_size {voxel_size} is too small for points spanning {high - low}")
    keys = np.zeros(0, np.int64)
    sums = np.zeros((0, 9))  # point, colour in [0, 1], direction to the camera
    counts = np.zeros(0, np.int64)
    for view in views():
        if not len(view.points):
            continue
        index = np.floor((view.points - origin) / voxel_size).astype(np.int64)
        key = (index[:, 0] * shape[1] + index[:, 1]) * shape[2] + index[:, 2]
        unique, inverse = np.unique(key, return_inverse=True)
        values = np.concatenate([view.points, view.colors / 255.0, view.camera_center - view.points], axis=1)
        view_sums = np.stack([np.bincount(inverse, values[:, c], len(unique)) for c in range(9)], axis=1)
        view_counts = np.bincount(inverse, minlength=len(unique))
        at = np.searchsorted(keys, unique)
        found = at < len(keys)
        found[found] = keys[at[found]] == unique[found]
        sums[at[found]] += view_sums[found]
        counts[at[found]] += view_counts[found]
        new = ~found
        keys = np.insert(keys, at[new], unique[new])
        sums = np.insert(sums, at[new], view_sums[new], axis=0)
        counts = np.insert(counts, at[new], view_counts[new])
    means = sums / counts[:, None]
    return means[:, :3], means[:, 3:6], means[:, 6:]


def fuse_points(views: Views, knn: int = 20, voxel_size: float | None = None) -> PointCloud:
    """One cloud from every view's points, with normals facing the camera each point came from.

    ``voxel_size`` (scene units) averages points per voxel first (:func:`voxel_means`), to bound the
    surface stage's time and this stage's memory. ``views``: the views' points, or a function giving
    them anew at each call, so that with ``voxel_size`` they are read one view at a time.
    """
    if voxel_size:
        listed = None if callable(views) else list(views)
        points, colors01, to_camera = voxel_means(views if listed is None else lambda: listed, voxel_size)
    else:
        listed = list(views() if callable(views) else views)
        points = np.concatenate([v.points for v in listed]) if listed else np.zeros((0, 3))
        colors01 = np.concatenate([v.colors for v in listed]) / 255.0 if listed else np.zeros((0, 3))
        centers = [np.broadcast_to(v.camera_center, v.points.shape) for v in listed]
        to_camera = np.concatenate(centers) - points if listed else points
        del listed, centers
    if len(points) == 0:
        return PointCloud(points, np.zeros((0, 3), np.uint8), np.zeros((0, 3)))
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    pcd.colors = o3d.utility.Vector3dVector(colors01)
    # the direction to the camera: Open3D orients the estimated normals by the normals a cloud has
    pcd.normals = o3d.utility.Vector3dVector(to_camera)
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

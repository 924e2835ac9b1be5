"""Exact ray casting of triangle meshes with Open3D's CPU ``RaycastingScene``.

Rays go through pixel centres (see ``mvsself.geometry.cameras``) with camera-frame
directions ``K^-1 [u, v, 1]``, whose z component is 1, so the hit distance Open3D
reports (in units of the direction's length) *is* the z-depth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mvsself.recon.meshes import Mesh
from mvsself.recon.open3d_lazy import o3d

MISS = np.iinfo(np.uint32).max  # Open3D's INVALID_ID


@dataclass
class Hits:
    depth: np.ndarray  # (H, W) z-depth, 0 where the ray hits nothing
    geometry_ids: np.ndarray  # (H, W) index of the mesh hit, MISS where none
    normals: np.ndarray  # (H, W, 3) unit world-frame normals of the hit triangles
    points: np.ndarray  # (H, W, 3) world-frame hit points (undefined where missed)
    ray_dirs: np.ndarray  # (H, W, 3) world-frame unit ray directions


def camera_rays(K: np.ndarray, cam_T_world: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """World-frame ray origin ``(3,)`` and directions ``(H, W, 3)`` whose camera-frame z is 1."""
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    pix = np.stack([u, v, np.ones_like(u)], axis=-1)
    dirs_cam = pix @ np.linalg.inv(K).T
    R, t = cam_T_world[:3, :3], cam_T_world[:3, 3]
    return -R.T @ t, dirs_cam @ R  # R^T d for each row d


class RaycastScene:
    """Several meshes in one scene; hits report which mesh (its index in ``meshes``)."""

    def __init__(self, meshes: list[Mesh]) -> None:
        if not meshes:
            raise ValueError("a ray-casting scene needs at least one mesh")
        self._scene = o3d.t.geometry.RaycastingScene()
        self._ids = []
        for mesh in meshes:
            if len(mesh.triangles) == 0:
                raise ValueError("cannot ray cast a mesh without triangles")
            self._ids.append(
                self._scene.add_triangles(
                    o3d.core.Tensor(mesh.vertices.astype(np.float32)), o3d.core.Tensor(mesh.triangles.astype(np.uint32))
                )
            )
        self._index_of = {gid: i for i, gid in enumerate(self._ids)}

    def cast(self, K: np.ndarray, cam_T_world: np.ndarray, width: int, height: int) -> Hits:
        origin, dirs = camera_rays(K, cam_T_world, width, height)
        rays = np.concatenate([np.broadcast_to(origin, dirs.shape), dirs], axis=-1).reshape(-1, 6)
        result = self._scene.cast_rays(o3d.core.Tensor(rays.astype(np.float32)))
        t_hit = result["t_hit"].numpy().reshape(height, width).astype(np.float64)
        hit = np.isfinite(t_hit)
        gids = result["geometry_ids"].numpy().reshape(height, width)
        geometry_ids = np.full((height, width), MISS, dtype=np.uint32)
        for gid, index in self._index_of.items():
            geometry_ids[gids == gid] = index
        normals = result["primitive_normals"].numpy().reshape(height, width, 3).astype(np.float64)
        points = origin + dirs * np.where(hit, t_hit, 0.0)[..., None]
        unit_dirs = dirs / np.linalg.norm(dirs, axis=-1, keepdims=True)
        return Hits(np.where(hit, t_hit, 0.0), geometry_ids, normals, points, unit_dirs)

    def render_depth(
        self,
        K: np.ndarray,
        cam_T_world: np.ndarray,
        width: int,
        height: int,
        depth_range: tuple[float, float] | None = None,
    ) -> np.ndarray:
        """z-depth ``(H, W)``; 0 where no surface is hit or the hit lies outside ``depth_range``."""
        depth = self.cast(K, cam_T_world, width, height).depth
        if depth_range is not None:
            depth[(depth < depth_range[0]) | (depth > depth_range[1])] = 0.0
        return depth

    def occluded(self, origins: np.ndarray, directions: np.ndarray, t_far: float = np.inf) -> np.ndarray:
        """(N,) bool: does anything lie on the segment ``origin + t * direction``, ``0 < t < t_far``?"""
        rays = np.concatenate([origins, directions], axis=-1).astype(np.float32)
        return self._scene.test_occlusions(o3d.core.Tensor(rays), tfar=float(t_far)).numpy().astype(bool)


def render_depth(
    mesh: Mesh,
    K: np.ndarray,
    cam_T_world: np.ndarray,
    width: int,
    height: int,
    depth_range: tuple[float, float] | None = None,
) -> np.ndarray:
    """z-depth ``(H, W)`` of ``mesh`` seen by the camera; 0 where there is no surface or it is out of range."""
    return RaycastScene([mesh]).render_depth(K, cam_T_world, width, height, depth_range)

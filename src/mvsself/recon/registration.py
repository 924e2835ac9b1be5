"""Registration and resampling of point clouds on numpy arrays: Open3D's ICP and crop volume.

Every function takes and returns float64 arrays ``(N, 3)`` (any length unit, the same for all
arguments) and 4x4 matrices; no Open3D object leaves this module. Transforms are named
``target_T_source``: they map source-frame points to the target frame, ``x_t = A x_s + b``.

* :func:`icp_point_to_point`: Open3D's ``registration_icp`` with point-to-point estimation
  (optionally with scale, Umeyama), the criteria passed through unchanged.
* :class:`CropVolume`: Open3D's ``SelectionPolygonVolume``, a polygon extruded along an axis.
* :func:`voxel_downsample`: Open3D's ``voxel_down_sample`` re-implemented in numpy (~3x faster on
  millions of points, the same centroids to the last bit; the output order differs).
* :func:`similarity_transform`: the least-squares similarity between corresponding points (Umeyama).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mvsself.recon.open3d_lazy import o3d

_AXES = {"x": 0, "y": 1, "z": 2}
_CROP_CHUNK = 1 << 22  # points per Open3D call: bounds the copy Open3D needs


@dataclass(frozen=True)
class IcpResult:
    """Outcome of :func:`icp_point_to_point`.

    ``target_T_source`` includes the initial transform; ``fitness`` is the fraction of source points
    with a target point within the correspondence distance, ``inlier_rmse`` their RMS distance.
    """

    target_T_source: np.ndarray  # (4, 4)
    fitness: float
    inlier_rmse: float


def _cloud(points: np.ndarray) -> o3d.geometry.PointCloud:
    return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(points, dtype=np.float64)))


def icp_point_to_point(
    points_source: np.ndarray,
    points_target: np.ndarray,
    max_correspondence_distance: float,
    target_T_source_init: np.ndarray | None = None,
    with_scaling: bool = False,
    relative_fitness: float = 1e-6,
    relative_rmse: float = 1e-6,
    max_iteration: int = 30,
) -> IcpResult:
    """Point-to-point ICP of ``points_source`` ``(N, 3)`` onto ``points_target`` ``(M, 3)`` (Open3D).

    Each iteration pairs every source point with its nearest target point within
    ``max_correspondence_distance`` and fits a rigid (``with_scaling``: similarity) transform to the
    pairs. Open3D stops after ``max_iteration`` updates or as soon as fitness *and* inlier RMSE both
    changed by less than ``relative_fitness`` / ``relative_rmse`` (absolute differences, despite the
    names). With no points on either side, or a degenerate fit (Open3D returns NaN when the pairs
    have no spread, e.g. all on one target point), the initial transform is returned with fitness 0.
    """
    init = np.eye(4) if target_T_source_init is None else np.asarray(target_T_source_init, dtype=np.float64)
    if not len(points_source) or not len(points_target):
        return IcpResult(init.copy(), 0.0, 0.0)
    reg = o3d.pipelines.registration
    criteria = reg.ICPConvergenceCriteria(
        relative_fitness=relative_fitness, relative_rmse=relative_rmse, max_iteration=max_iteration
    )
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        result = reg.registration_icp(
            _cloud(points_source),
            _cloud(points_target),
            max_correspondence_distance,
            init,
            reg.TransformationEstimationPointToPoint(with_scaling),
            criteria,
        )
    target_T_source = np.asarray(result.transformation).copy()
    if not np.isfinite(target_T_source).all():
        return IcpResult(init.copy(), 0.0, 0.0)
    return IcpResult(target_T_source, float(result.fitness), float(result.inlier_rmse))


@dataclass(frozen=True)
class CropVolume:
    """Open3D's ``SelectionPolygonVolume``: a polygon in the plane normal to ``orthogonal_axis``, extruded
    over ``[axis_min, axis_max]`` along it.

    ``polygon`` ``(K, 3)``: only its two coordinates other than ``orthogonal_axis`` are used. Open3D's
    rule (``CropInPolygon``): a point is inside when ``axis_min <= p[axis] <= axis_max`` (inclusive)
    and an odd number of polygon edges cross its row (``v``) at ``u`` strictly below ``p[u]``, where an
    edge crosses when one end has ``v < p[v]`` and the other ``v >= p[v]``.
    """

    orthogonal_axis: str  # "x" | "y" | "z" (case-insensitive, as Open3D)
    axis_min: float
    axis_max: float
    polygon: np.ndarray  # (K, 3), K >= 3

    def __post_init__(self) -> None:
        if self.orthogonal_axis.lower() not in _AXES:
            raise ValueError(f"orthogonal_axis must be one of x, y, z, got {self.orthogonal_axis!r}")
        polygon = np.asarray(self.polygon, dtype=np.float64)
        if polygon.ndim != 2 or polygon.shape[1] != 3 or len(polygon) < 3 or not np.isfinite(polygon).all():
            raise ValueError(f"the crop polygon must be (K >= 3, 3) finite, got shape {polygon.shape}")
        if not self.axis_min <= self.axis_max:
            raise ValueError(f"axis_min {self.axis_min} > axis_max {self.axis_max}")
        object.__setattr__(self, "polygon", polygon)

    def _o3d(self) -> o3d.visualization.SelectionPolygonVolume:
        volume = o3d.visualization.SelectionPolygonVolume()
        volume.orthogonal_axis = self.orthogonal_axis.upper()
        volume.axis_min, volume.axis_max = float(self.axis_min), float(self.axis_max)
        volume.bounding_polygon = o3d.utility.Vector3dVector(self.polygon)
        return volume

    def contains(self, points: np.ndarray) -> np.ndarray:
        """``(N,)`` bool: the points ``(N, 3)`` that Open3D's ``crop_point_cloud`` keeps."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        inside = np.zeros(len(points), dtype=bool)
        volume = self._o3d()
        with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
            for start in range(0, len(points), _CROP_CHUNK):
                chunk = points[start : start + _CROP_CHUNK]
                kept = np.asarray(volume.crop_in_polygon(_cloud(chunk)), dtype=np.intp)
                inside[start + kept] = True
        return inside


def voxel_downsample(points: np.ndarray, voxel_size: float) -> np.ndarray:
    """Centroids ``(K, 3)`` of the points ``(N, 3)`` in each occupied voxel, as Open3D's ``voxel_down_sample``.

    The grid starts at ``points.min(0) - voxel_size / 2``; voxel ``floor((p - origin) / voxel_size)``.
    The centroids are sorted by voxel (Open3D's come in hash order).
    """
    if voxel_size <= 0:
        raise ValueError(f"voxel_size must be positive, got {voxel_size}")
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(points) == 0:
        return points.copy()
    origin = points.min(axis=0) - voxel_size * 0.5
    index = np.floor((points - origin) / voxel_size).astype(np.int64)
    dims = index.max(axis=0) + 1
    if np.prod(dims.astype(np.float64)) < 2.0**62:
        key = (index[:, 0] * dims[1] + index[:, 1]) * dims[2] + index[:, 2]
        _, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
    else:  # a grid too large for one int64 key
        _, inverse, counts = np.unique(index, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    # bincount adds in input order, as Open3D's accumulation: the same sums, bit for bit.
    sums = np.stack([np.bincount(inverse, weights=points[:, k], minlength=len(counts)) for k in range(3)], axis=1)
    return sums / counts[:, None]


def similarity_transform(points_source: np.ndarray, points_target: np.ndarray, with_scaling: bool = True) -> np.ndarray:
    """``target_T_source`` ``(4, 4)`` minimising ``sum |target_i - (s R source_i + t)|^2`` (Umeyama 1991).

    ``points_source`` and ``points_target`` ``(N, 3)`` correspond row by row, N >= 3 and not collinear.
    ``R`` is a proper rotation (no reflection); ``s = 1`` without scaling.
    """
    src = np.asarray(points_source, dtype=np.float64).reshape(-1, 3)
    dst = np.asarray(points_target, dtype=np.float64).reshape(-1, 3)
    if len(src) != len(dst) or len(src) < 3:
        raise ValueError(f"need >= 3 corresponding points, got {len(src)} and {len(dst)}")
    mu_src, mu_dst = src.mean(axis=0), dst.mean(axis=0)
    src_c, dst_c = src - mu_src, dst - mu_dst
    cov = dst_c.T @ src_c / len(src)
    u, sigma, vt = np.linalg.svd(cov)
    if sigma[1] <= 1e-12 * max(sigma[0], 1e-300):
        raise ValueError("the corresponding points are (nearly) collinear: no unique transform")
    flip = np.diag([1.0, 1.0, np.sign(np.linalg.det(u) * np.linalg.det(vt)) or 1.0])
    rotation = u @ flip @ vt
    scale = float(np.trace(np.diag(sigma) @ flip) / (src_c**2).sum(axis=1).mean()) if with_scaling else 1.0
    target_T_source = np.eye(4)
    target_T_source[:3, :3] = scale * rotation
    target_T_source[:3, 3] = mu_dst - scale * rotation @ mu_src
    return target_T_source


def transform_points(target_T_source: np.ndarray, points_source: np.ndarray) -> np.ndarray:
    """``(N, 3)`` points mapped by the affine ``target_T_source`` ``(4, 4)``: ``A x + b``."""
    points_source = np.asarray(points_source, dtype=np.float64).reshape(-1, 3)
    return points_source @ target_T_source[:3, :3].T + target_T_source[:3, 3]

"""Registration primitives: Open3D's ICP and crop volume, the numpy voxel grid, Umeyama; known answers."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest

from mvsself.recon.registration import (
    CropVolume,
    icp_point_to_point,
    similarity_transform,
    transform_points,
    voxel_downsample,
)


def _similarity(scale: float, rotvec, t) -> np.ndarray:
    angle = np.linalg.norm(rotvec)
    k = np.asarray(rotvec, float) / angle
    skew = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    T = np.eye(4)
    T[:3, :3] = scale * (np.eye(3) + np.sin(angle) * skew + (1 - np.cos(angle)) * skew @ skew)
    T[:3, 3] = t
    return T


def test_voxel_downsample_averages_each_voxel_as_open3d():
    # Grid origin = min - voxel / 2 = (-0.5, -0.5, -0.5): points 0 and 0.4 share voxel 0, 0.6 is in voxel 1.
    points = np.array([[0.0, 0.0, 0.0], [0.4, 0.0, 0.0], [0.6, 0.0, 0.0], [0.0, 2.0, 0.0]])
    assert voxel_downsample(points, 1.0).tolist() == [[0.2, 0.0, 0.0], [0.0, 2.0, 0.0], [0.6, 0.0, 0.0]]
    rng = np.random.default_rng(0)
    cloud = rng.uniform(-1, 1, (20_000, 3)) * [1.0, 2.0, 0.1]
    ours = voxel_downsample(cloud, 0.05)
    theirs = np.asarray(o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cloud)).voxel_down_sample(0.05).points)
    assert len(ours) == len(theirs) < len(cloud)
    assert (ours[np.lexsort(ours.T)] == theirs[np.lexsort(theirs.T)]).all()  # bit for bit, up to order
    assert voxel_downsample(np.zeros((0, 3)), 0.1).shape == (0, 3)
    with pytest.raises(ValueError, match="positive"):
        voxel_downsample(cloud, 0.0)


def test_crop_volume_follows_open3ds_rule():
    triangle = np.array([[0.0, 9.0, 0.0], [4.0, 9.0, 0.0], [0.0, 9.0, 4.0]])  # in x-z, the y values unused
    volume = CropVolume("y", -1.0, 1.0, triangle)
    points = np.array(
        [
            [1.0, 0.0, 1.0],  # inside
            [1.0, 1.0, 1.0],  # on axis_max: inclusive
            [1.0, -1.0, 1.0],  # on axis_min: inclusive
            [1.0, 1.001, 1.0],  # beyond axis_max
            [3.0, 0.0, 3.0],  # beyond the hypotenuse
            [-0.5, 0.0, 1.0],  # left of the polygon
            [5.0, 0.0, 1.0],  # right of it
        ]
    )
    assert volume.contains(points).tolist() == [True, True, True, False, False, False, False]
    # Edges: the crossing test counts polygon nodes strictly left of the point, so a point on the left
    # edge (x = 0) is outside and one on the hypotenuse inside; no edge crosses the row of the bottom
    # edge (z = 0): one end must lie strictly below it.
    edges = np.array([[0.0, 0.0, 1.0], [3.0, 0.0, 1.0], [1.0, 0.0, 0.0], [1.0, 0.0, 1e-9]])
    assert volume.contains(edges).tolist() == [False, True, False, True]
    # Large random clouds, in chunks, agree with Open3D's own crop_point_cloud.
    rng = np.random.default_rng(1)
    cloud = rng.uniform(-1, 5, (50_000, 3))
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cloud))
    kept = np.asarray(volume._o3d().crop_point_cloud(pcd).points)
    assert (cloud[volume.contains(cloud)] == kept).all() and 0 < len(kept) < len(cloud)


def test_crop_volume_validates():
    square = [[0, 0, 0], [1, 0, 0], [1, 1, 0]]
    with pytest.raises(ValueError, match="orthogonal_axis"):
        CropVolume("w", 0.0, 1.0, np.array(square))
    with pytest.raises(ValueError, match="K >= 3"):
        CropVolume("z", 0.0, 1.0, np.array(square[:2]))
    with pytest.raises(ValueError, match="axis_min"):
        CropVolume("z", 2.0, 1.0, np.array(square))


def test_similarity_transform_recovers_a_known_similarity():
    rng = np.random.default_rng(2)
    source = rng.normal(size=(30, 3))
    target_T_source = _similarity(2.5, [0.3, -1.0, 0.4], [1.0, 2.0, -3.0])
    target = transform_points(target_T_source, source)
    assert np.allclose(similarity_transform(source, target), target_T_source, atol=1e-12)
    rigid = similarity_transform(source, transform_points(_similarity(1.0, [0, 0, 2.0], [0, 1, 0]), source), False)
    assert np.allclose(rigid, _similarity(1.0, [0, 0, 2.0], [0, 1, 0]), atol=1e-12)
    # A mirrored target still gets a proper rotation (det +1).
    assert np.linalg.det(similarity_transform(source, source * [1, 1, -1])[:3, :3]) > 0
    with pytest.raises(ValueError, match="collinear"):
        similarity_transform(np.outer(np.arange(5.0), [1, 2, 3]), np.outer(np.arange(5.0), [3, 2, 1]))
    with pytest.raises(ValueError, match=">= 3"):
        similarity_transform(source[:2], target[:2])


def test_icp_recovers_a_small_rigid_motion_and_a_scale():
    rng = np.random.default_rng(3)
    target = rng.uniform(-1, 1, (3000, 3))
    target_T_source = _similarity(1.0, [0.01, 0.02, -0.015], [0.01, -0.02, 0.005])
    source = transform_points(np.linalg.inv(target_T_source), target)
    result = icp_point_to_point(source, target, 0.2, max_iteration=50)
    assert np.allclose(result.target_T_source, target_T_source, atol=1e-9)
    assert result.fitness == 1.0 and result.inlier_rmse < 1e-9
    scaled = _similarity(1.01, [0.0, 0.01, 0.0], [0.0, 0.0, 0.01])
    result = icp_point_to_point(transform_points(np.linalg.inv(scaled), target), target, 0.2, with_scaling=True)
    assert np.allclose(result.target_T_source, scaled, atol=1e-9)
    # Starting from the answer there is nothing to do; init is part of the returned transform.
    result = icp_point_to_point(source, target, 0.2, target_T_source_init=target_T_source)
    assert np.allclose(result.target_T_source, target_T_source, atol=1e-12)


def test_icp_without_points_or_correspondences_keeps_the_initial_transform():
    points = np.random.default_rng(4).uniform(size=(100, 3))
    init = _similarity(1.0, [0, 0, 0.1], [1.0, 0, 0])
    for source, target in ((np.zeros((0, 3)), points), (points, np.zeros((0, 3)))):
        result = icp_point_to_point(source, target, 0.1, target_T_source_init=init)
        assert (result.target_T_source == init).all() and result.fitness == 0.0
    far = icp_point_to_point(points + 10.0, points, 0.1)
    assert (far.target_T_source == np.eye(4)).all() and far.fitness == 0.0
    # All pairs on one target point: Open3D's scaled fit is NaN; the initial transform is kept.
    blob = icp_point_to_point(points * 1e-3, np.zeros((1, 3)), 1.0, with_scaling=True)
    assert np.isfinite(blob.target_T_source).all()

"""Filtering, fusion, Poisson and rendering on the synthetic scenes' exact ground truth."""

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree

from mvsself.data.datamodules import SyntheticDataModule
from mvsself.io import read_pfm, read_ply
from mvsself.io.ply import PointCloud
from mvsself.recon import ConsistencyFilter, EmptyCloudError, PoissonSurface
from mvsself.recon.fuse import fuse_points, view_points
from mvsself.recon.meshes import Mesh, read_mesh, write_mesh
from mvsself.recon.render import render_depth


def _scene(tiny_synthetic):
    root, generator = tiny_synthetic
    dm = SyntheticDataModule(
        str(root), generator, n_src_views={"train": 2, "val": 2, "test": 2}, depth_source={"train": "gt"}
    )
    return dm.scenes("train")[0]


def _gt(scene):
    out = {}
    for v, view in scene.views.items():
        c = view.camera
        out[v] = (read_pfm(view.depth), c.K, c.cam_T_world)
    return out


def _count(check, gt, v, neighbours, depths=None):
    depths = depths or {u: d for u, (d, _, _) in gt.items()}
    t = lambda a: torch.from_numpy(np.ascontiguousarray(a)).float()  # noqa: E731
    return check.consistent_views(
        t(depths[v]),
        t(gt[v][1]),
        t(gt[v][2]),
        torch.stack([t(depths[s]) for s in neighbours]),
        torch.stack([t(gt[s][1]) for s in neighbours]),
        torch.stack([t(gt[s][2]) for s in neighbours]),
    )


def test_consistent_depths_survive_and_a_corrupted_view_is_removed(tiny_synthetic):
    scene = _scene(tiny_synthetic)
    gt = _gt(scene)
    check = ConsistencyFilter(r_max=1.0, n_min=1, n_neighbors=4)
    v = 0
    neighbours = check.neighbours(scene.pairs, v, gt)
    assert len(neighbours) == 4
    kept_clean = check.keep(_count(check, gt, v, neighbours)).float().mean()
    depths = {u: d for u, (d, _, _) in gt.items()}
    bad = neighbours[0]
    depths[bad] = np.where(depths[bad] > 0, depths[bad] + 25.0, 0).astype(np.float32)  # one wrong view
    kept_bad_view = check.keep(_count(check, gt, bad, check.neighbours(scene.pairs, bad, gt), depths))
    kept_ref = check.keep(_count(check, gt, v, neighbours, depths)).float().mean()
    assert kept_clean > 0.7
    assert kept_bad_view.float().mean() < 0.01  # no other view agrees with the corrupted one
    assert kept_ref > kept_clean - 0.1  # the others still agree among themselves
    relative = ConsistencyFilter(r_max=0.002, relative=True, n_min=1, n_neighbors=4)
    assert relative.keep(_count(relative, gt, v, neighbours)).float().mean() > 0.7


def test_filter_options_are_checked():
    with pytest.raises(ValueError, match="r_max"):
        ConsistencyFilter(r_max=0)
    with pytest.raises(ValueError, match="min_confidence"):
        ConsistencyFilter(min_confidence=2)
    with pytest.raises(ValueError, match="confidence map"):
        ConsistencyFilter(min_confidence=0.5).keep(torch.ones(2, 2, dtype=torch.int32) * 5)


def test_fused_ground_truth_points_lie_on_the_surface_with_outward_normals(tiny_synthetic):
    scene = _scene(tiny_synthetic)
    gt = _gt(scene)
    views = [view_points(d, d > 0, K, T) for d, K, T in gt.values()]
    cloud = fuse_points(views, knn=12)
    stl = read_ply(scene.eval_gt.points).points
    distance, _ = cKDTree(stl).query(cloud.points)
    assert len(cloud.points) > 10_000
    assert np.median(distance) < 1.5  # GT points are 2 units apart in the tiny data
    # normals face the cameras that saw the points
    centers = np.concatenate([np.broadcast_to(v.camera_center, v.points.shape) for v in views])
    facing = (cloud.normals * (centers - cloud.points)).sum(-1) > 0
    assert facing.mean() > 0.99


def _sphere_cloud(n=4000, radius=50.0, seed=0):
    rng = np.random.default_rng(seed)
    normals = rng.normal(size=(n, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return PointCloud(normals * radius + [0, 0, 500], None, normals)


def test_poisson_of_a_sphere_is_a_sphere_and_trimming_uses_the_quantile(tmp_path):
    cloud = _sphere_cloud()
    mesh = PoissonSurface(depth=6, density_quantile=0.0)(cloud)
    radii = np.linalg.norm(mesh.vertices - [0, 0, 500], axis=1)
    assert abs(np.median(radii) - 50) < 1.0
    trimmed = PoissonSurface(depth=6, density_quantile=0.3)(cloud)
    assert len(trimmed.vertices) < 0.8 * len(mesh.vertices)
    write_mesh(tmp_path / "sphere.ply", mesh)
    back = read_mesh(tmp_path / "sphere.ply")
    np.testing.assert_allclose(back.vertices, mesh.vertices, atol=1e-6)


def test_poisson_on_an_empty_or_tiny_cloud_is_a_clear_error():
    with pytest.raises(EmptyCloudError, match="0 points"):
        PoissonSurface()(PointCloud(np.zeros((0, 3)), None, np.zeros((0, 3))))
    with pytest.raises(EmptyCloudError, match="at least 100"):
        PoissonSurface()(_sphere_cloud(n=20))
    assert len(fuse_points([]).points) == 0


def test_a_plane_mesh_renders_to_the_analytic_depth_and_range_clips():
    plane = Mesh(
        np.array([[-1000, -1000, 600], [1000, -1000, 600], [1000, 1000, 600], [-1000, 1000, 600]], float),
        np.array([[0, 1, 2], [0, 2, 3]], np.int32),
    )
    K = np.array([[100.0, 0, 31.5], [0, 100.0, 23.5], [0, 0, 1]])
    T = np.eye(4)
    T[:3, 3] = [10, -5, 100]  # camera centre at (-10, 5, -100): the plane is 700 in front
    depth = render_depth(plane, K, T, 64, 48)
    np.testing.assert_allclose(depth, 700.0, atol=1e-3)
    assert (render_depth(plane, K, T, 64, 48, depth_range=(100.0, 650.0)) == 0).all()


def test_max_distance_removes_the_surface_poisson_invents_over_a_hole():
    cloud = _sphere_cloud()
    keep = cloud.points[:, 2] < 500 + 25  # the cap above z = 525 left out: Poisson closes it anyway
    holed = PointCloud(cloud.points[keep], None, cloud.normals[keep])
    closed = PoissonSurface(depth=6, density_quantile=0.0)(holed)
    trimmed = PoissonSurface(depth=6, density_quantile=0.0, max_distance=3.0)(holed)
    assert (closed.vertices[:, 2] > 540).any()  # the invented lid
    assert not (trimmed.vertices[:, 2] > 530).any()
    assert (trimmed.vertices[:, 2] < 510).mean() > 0.6  # the supported part stays
    with pytest.raises(ValueError, match="max_distance"):
        PoissonSurface(max_distance=0)


def test_voxel_fusion_is_open3ds_voxel_average_read_one_view_at_a_time():
    import open3d as o3d

    from mvsself.recon.fuse import ViewPoints, voxel_means

    rng = np.random.default_rng(0)
    views = [
        ViewPoints(rng.normal(size=(3000, 3)) * 10, rng.integers(0, 256, (3000, 3)).astype(np.uint8), c)
        for c in rng.normal(size=(4, 3)) * 100
    ]
    passes = []

    def streamed():  # gives one view at a time, and records how many it has given out in each pass
        passes.append(0)
        for view in views:
            passes[-1] += 1
            yield view

    points, colors, directions = voxel_means(streamed, 0.7)
    assert passes == [4, 4]  # the bounds, then the sums
    every = np.concatenate([v.points for v in views])
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(every))
    pcd.colors = o3d.utility.Vector3dVector(np.concatenate([v.colors for v in views]) / 255.0)
    centers = np.concatenate([np.broadcast_to(v.camera_center, v.points.shape) for v in views])
    pcd.normals = o3d.utility.Vector3dVector(centers - every)
    expected = pcd.voxel_down_sample(0.7)
    ours, theirs = np.lexsort(points.T), np.lexsort(np.asarray(expected.points).T)
    assert len(points) == len(expected.points) < len(every)
    np.testing.assert_allclose(points[ours], np.asarray(expected.points)[theirs], atol=1e-9)
    np.testing.assert_allclose(colors[ours], np.asarray(expected.colors)[theirs], atol=1e-12)
    np.testing.assert_allclose(directions[ours], np.asarray(expected.normals)[theirs], atol=1e-9)
    # fuse_points streams a function's views and gives the cloud of the same views listed
    listed, streamed_cloud = fuse_points(views, knn=8, voxel_size=0.7), fuse_points(streamed, knn=8, voxel_size=0.7)
    np.testing.assert_array_equal(listed.points, streamed_cloud.points)
    np.testing.assert_array_equal(listed.colors, streamed_cloud.colors)
    np.testing.assert_array_equal(listed.normals, streamed_cloud.normals)
    with pytest.raises(ValueError, match="voxel_size must be positive"):
        voxel_means(lambda: views, 0.0)


def test_poisson_threads_per_rank_are_the_nodes_cores_shared_by_its_ranks(monkeypatch):
    from mvsself import dist

    monkeypatch.setattr(dist.os, "sched_getaffinity", lambda pid: set(range(16)))
    monkeypatch.setenv("LOCAL_WORLD_SIZE", "4")
    assert PoissonSurface(n_threads="per_rank").threads() == 4
    assert PoissonSurface(n_threads=3).threads() == 3 and PoissonSurface().threads() == -1
    with pytest.raises(ValueError, match="n_threads"):
        PoissonSurface(n_threads="all")
    with pytest.raises(ValueError, match="n_threads"):
        PoissonSurface(n_threads=0)

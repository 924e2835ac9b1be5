"""The fusion primitive (ConsistencyFilter) on a fronto-parallel plane with known answers.

Cameras look down +z with identity rotations, centres on the x axis ``baseline`` apart, so a
plane at z = 500 has depth 500 in every view and a baseline of 5 units moves its image by exactly
``f * b / z = 1`` pixel (to the left: view ``v`` sees view 0's columns ``u >= v``): re-projections
land on pixel centres and the bilinear reads are exact.
"""

import numpy as np
import pytest

from mvsself.recon import ConsistencyFilter

F, Z, H, W = 100.0, 500.0, 48, 64
K = np.array([[F, 0, W / 2], [0, F, H / 2], [0, 0, 1]])


def _rig(n_views: int, baseline: float) -> dict[int, tuple[np.ndarray, np.ndarray, np.ndarray, None]]:
    maps = {}
    for v in range(n_views):
        cam_T_world = np.eye(4)
        cam_T_world[0, 3] = -baseline * v  # centre at (baseline * v, 0, 0)
        maps[v] = (np.full((H, W), Z, np.float32), K, cam_T_world, None)
    return maps


def _pairs(n_views: int) -> dict[int, list[tuple[int, float]]]:
    return {v: [(u, 1.0) for u in range(n_views) if u != v] for v in range(n_views)}


def _with_depth(maps, view: int, depth: np.ndarray):
    _, K_, T, conf = maps[view]
    return {**maps, view: (depth.astype(np.float32), K_, T, conf)}


def test_noise_free_views_of_a_plane_fuse_to_the_plane_exactly():
    maps, pairs = _rig(5, 5.0), _pairs(5)
    check = ConsistencyFilter(r_max=0.5, n_min=2, n_neighbors=None, average=True)
    fused = check.fuse_scene(maps, pairs)
    for result in fused.values():
        emitted = result.emitted
        assert emitted.mean() > 0.8  # all but the columns that fewer than 3 others see
        assert np.abs(result.depth[emitted] - Z).max() < 1e-3
        assert (result.consistent == emitted).all()


def test_averaging_n_consistent_noisy_views_divides_the_error_by_about_sqrt_n():
    n_views, sigma = 9, 0.5
    rng = np.random.default_rng(0)
    maps = _rig(n_views, 5.0)
    for v in range(n_views):
        maps = _with_depth(maps, v, Z + sigma * rng.standard_normal((H, W)))
    check = ConsistencyFilter(r_max=10 * sigma, n_min=0, n_neighbors=None, average=True)
    result = check.fuse_view(0, maps, _pairs(n_views))
    plain = ConsistencyFilter(r_max=10 * sigma, n_min=0, n_neighbors=None).fuse_view(0, maps, _pairs(n_views))
    # view v sees view 0's pixels at u >= v (1 px of disparity per view): all 8 others see u >= 9
    # (the last row and column 8 fall a hair outside some sources: float rounding)
    inner = (slice(0, H - 1), slice(9, W))
    error_avg = np.std(result.depth[inner] - Z)
    error_one = np.std(plain.depth[inner] - Z)
    assert error_one == pytest.approx(sigma, rel=0.1)
    assert error_avg == pytest.approx(sigma / np.sqrt(n_views), rel=0.15)


def test_a_view_that_disagrees_is_left_out_of_the_average_and_of_the_cloud():
    maps, pairs = _rig(5, 5.0), _pairs(5)
    maps = _with_depth(maps, 3, np.full((H, W), Z + 25.0))
    check = ConsistencyFilter(r_max=1.0, n_min=1, n_neighbors=None, average=True)
    fused = check.fuse_scene(maps, pairs)
    assert not fused[3].emitted.any()  # nobody agrees with the wrong view
    good = fused[0].emitted
    assert good.mean() > 0.8 and np.abs(fused[0].depth[good] - Z).max() < 1e-3  # its depths never enter


def test_the_pixel_and_disparity_tests_have_the_analytic_threshold():
    # baseline 50: 10 px of disparity; a source depth of Z + d moves both the re-projected pixel and the
    # disparity by f b |1/Z - 1/(Z + d)|: 0.099 px for d = 5, 0.157 px for d = 8
    for d, agrees in ((5.0, True), (8.0, False)):
        maps = _with_depth(_rig(2, 50.0), 1, np.full((H, W), Z + d))
        for check in (
            ConsistencyFilter(r_max=None, pixel_max=0.13, n_min=0, n_neighbors=None),
            ConsistencyFilter(r_max=None, disparity_max=0.13, n_min=0, n_neighbors=None),
        ):
            seen = check.fuse_view(0, maps, _pairs(2)).consistent[:, 10:]
            assert seen.all() == agrees and seen.any() == agrees
    # the depth test alone passes both at r_max = 10
    maps = _with_depth(_rig(2, 50.0), 1, np.full((H, W), Z + 8.0))
    assert ConsistencyFilter(r_max=10.0, n_min=0).fuse_view(0, maps, _pairs(2)).consistent[:, 10:].all()


def test_unique_emits_each_surface_pixel_once_and_keeps_the_union():
    maps, pairs = _rig(5, 5.0), _pairs(5)
    every = ConsistencyFilter(r_max=0.5, n_min=1, n_neighbors=None)
    once = ConsistencyFilter(r_max=0.5, n_min=1, n_neighbors=None, unique=True)
    all_points = sum(int(r.emitted.sum()) for r in every.fuse_scene(maps, pairs).values())
    fused = once.fuse_scene(maps, pairs)
    unique_points = sum(int(r.emitted.sum()) for r in fused.values())
    # the plane strip the rig sees is W + 4 columns wide; every column of it is emitted once (rows x columns)
    assert unique_points <= H * (W + 4)
    assert unique_points < all_points / 3
    assert fused[0].emitted.sum() == every.fuse_view(0, maps, pairs).emitted.sum()  # the first view loses nothing
    assert all(r.consistent.sum() >= r.emitted.sum() for r in fused.values())


def test_options_are_checked():
    with pytest.raises(ValueError, match="at least one"):
        ConsistencyFilter(r_max=None)
    with pytest.raises(ValueError, match="disparity_max"):
        ConsistencyFilter(disparity_max=-1)

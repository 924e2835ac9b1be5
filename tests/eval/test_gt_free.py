"""Ground-truth-free measures with known answers: an exact integer disparity, masks, splats."""

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from mvsself.eval.gt_free import (
    consistent_fractions,
    mask_agreement,
    photometric_error,
    point_origins,
    scene_photometric_errors,
)
from mvsself.eval.pictures import cloud_picture

F, BASELINE, DEPTH, H, W = 100.0, 10.0, 250.0, 24, 32  # disparity f b / d = 4 px exactly


def _K() -> np.ndarray:
    return np.array([[F, 0, W / 2], [0, F, H / 2], [0, 0, 1]])


def _pose(x: float) -> np.ndarray:
    """A camera at world x (looking down +z): x_cam = x_world - x."""
    T = np.eye(4)
    T[0, 3] = -x
    return T


def _rig():
    rng = np.random.default_rng(0)
    ref = rng.random((H, W + 4, 3)).astype(np.float32)
    # The source camera sits BASELINE to the right: world point at ref pixel u is at u - 4 there.
    views = {
        0: SimpleNamespace(image=ref[:, :W], depth=np.full((H, W), DEPTH, np.float32), K=_K(), cam_T_world=_pose(0)),
        1: SimpleNamespace(image=ref[:, 4:], depth=np.full((H, W), DEPTH, np.float32), K=_K(), cam_T_world=_pose(10)),
    }
    return views


def _error(views, depth_ref):
    t = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float32)  # noqa: E731
    ref, src = views[0], views[1]
    return photometric_error(
        t(ref.image).permute(2, 0, 1),
        t(depth_ref),
        t(ref.K),
        t(ref.cam_T_world),
        t(src.image).permute(2, 0, 1)[None],
        t(src.K)[None],
        t(src.cam_T_world)[None],
    )


def test_the_right_depth_reprojects_exactly_and_a_wrong_one_does_not():
    views = _rig()
    error, valid = _error(views, views[0].depth)
    # Reference pixels u < 4 project outside the source; the rest read an exact pixel centre.
    assert valid[:, :4].sum() == 0 and valid[:, 4:].all()
    assert error[valid].max() < 1e-5
    wrong, wrong_valid = _error(views, np.full((H, W), 2 * DEPTH, np.float32))  # disparity 2 px
    assert wrong_valid[:, 2:].all() and wrong[wrong_valid].mean() > 0.2  # uniform noise: E|a - b| = 1/3
    assert torch.isinf(error[~valid]).all()


def test_scene_error_averages_defined_pixels_and_honours_masks():
    views = _rig()
    pairs = {0: [(1, 1.0)], 1: [(0, 1.0)]}
    views[1].depth = np.full((H, W), 2 * DEPTH, np.float32)  # view 1 wrong, view 0 right
    both = scene_photometric_errors(views, pairs)
    assert both.keys() == {"photo_err"}
    masks = {0: np.ones((H, W), bool), 1: np.zeros((H, W), bool)}
    errors = scene_photometric_errors(views, pairs, masks=masks)
    assert errors["photo_err_in_mask"] < 1e-5 < both["photo_err"] == errors["photo_err"]
    assert np.isnan(scene_photometric_errors(views, {0: [], 1: []})["photo_err"])


def test_consistent_fractions_count_pixels_and_mask_pixels():
    kept = {0: np.array([[True, True], [False, False]]), 1: np.array([[True, False], [False, False]])}
    masks = {0: np.array([[True, False], [True, False]]), 1: np.array([[True, True], [True, True]])}
    out = consistent_fractions(kept, masks)
    assert out["consistent"] == pytest.approx(3 / 8)
    assert out["consistent_in_mask"] == pytest.approx(2 / 6)
    assert "consistent_in_mask" not in consistent_fractions(kept, None)


def test_mask_agreement_of_a_plane_patch():
    # One point per pixel centre of the rows 8..15, columns 8..23 of the reference view.
    v, u = np.mgrid[8:16, 8:24].astype(np.float64)
    points = np.stack([(u - W / 2) * DEPTH / F, (v - H / 2) * DEPTH / F, np.full_like(u, DEPTH)], -1).reshape(-1, 3)
    view = SimpleNamespace(K=_K(), cam_T_world=_pose(0))
    exact = np.zeros((H, W), bool)
    exact[8:16, 8:24] = True
    out = mask_agreement(points, {0: view}, {0: exact})
    assert out == {"mask_inside": 1.0, "mask_covered": 1.0}
    larger = exact.copy()
    larger[0:8, 8:24] = True  # twice the area: still inside, half covered
    assert mask_agreement(points, {0: view}, {0: larger}) == {"mask_inside": 1.0, "mask_covered": 0.5}
    left = np.zeros((H, W), bool)
    left[8:16, 8:16] = True  # half the points fall outside
    out = mask_agreement(points, {0: view}, {0: left}, chunk=7)  # chunks do not change the answer
    assert out == {"mask_inside": 0.5, "mask_covered": 1.0}
    behind = points * np.array([1, 1, -1])  # behind the camera: seen by no view
    assert np.isnan(mask_agreement(behind, {0: view}, {0: exact})["mask_inside"])


def test_object_points_are_checked_against_the_other_views_masks():
    # every pixel of view 0 fused at the plane; its object is rows 8..15, columns 8..23, which view 1
    # (4 px disparity) sees at columns 4..19
    views = _rig()
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    points = np.stack([(u - W / 2) * DEPTH / F, (v - H / 2) * DEPTH / F, np.full_like(u, DEPTH)], -1).reshape(-1, 3)
    kept = {0: np.ones((H, W), bool), 1: np.zeros((H, W), bool)}
    object_0 = np.zeros((H, W), bool)
    object_0[8:16, 8:24] = True

    def object_inside(mask_1):
        masks = {0: object_0, 1: mask_1}
        origins = point_origins(kept, views, masks)
        assert origins[0].tolist() == [0] * (H * W) and origins[1].sum() == object_0.sum()
        return mask_agreement(points, views, masks, origins)["object_inside"]

    seen_there = np.zeros((H, W), bool)
    seen_there[8:16, 4:20] = True
    assert object_inside(seen_there) == 1.0
    left_half = np.zeros((H, W), bool)
    left_half[8:16, 4:12] = True
    assert object_inside(left_half) == 0.5
    # a point's own view does not count: inside view 0's mask, outside view 1's empty one
    assert object_inside(np.zeros((H, W), bool)) == 0.0
    # without origins the measure is not computed; mask_inside counts the background points too
    out = mask_agreement(points, views, {0: object_0, 1: seen_there})
    assert "object_inside" not in out and out["mask_inside"] < 0.5


def test_cloud_picture_keeps_the_nearest_point_and_splats_its_radius():
    K = _K()
    # Two points on the optical axis (pixel (12, 16)): the nearer (red) must win.
    points = np.array([[0.0, 0.0, 500.0], [0.0, 0.0, 300.0]])
    colors = np.array([[0, 0, 255], [255, 0, 0]], np.uint8)
    picture = cloud_picture(points, colors, K, np.eye(4), (W, H))
    assert picture[12, 16].tolist() == [1.0, 0.0, 0.0]
    assert (picture.sum(-1) > 0).sum() == 1
    splat = cloud_picture(points, colors, K, np.eye(4), (W, H), radius=1)
    assert (splat.sum(-1) > 0).sum() == 9 and splat[11:14, 15:18, 0].min() == 1.0

"""DTU point-cloud evaluation (official MATLAB protocol) against analytic answers.

The ground truth is a 41x41 grid of spacing 0.5 on ``z = 0`` (x, y in [0, 20] mm), the plane
``z > -1`` and a mask of 1 mm voxels that covers the grid for ``|z| <= 2``; it is written with the
io writers and read back through :func:`load_dtu_ground_truth`.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from mvsself.data.layouts import parse_dtu_training_scan
from mvsself.eval.dtu import (
    DTUGroundTruth,
    above_plane,
    dtu_distances,
    dtu_scores,
    evaluate_dtu_cloud,
    in_obs_mask,
    load_dtu_ground_truth,
    reduce_points,
)
from mvsself.io.dtu_gt import ObsMask, write_obs_mask, write_plane
from mvsself.io.ply import PointCloud, write_ply
from mvsself.types import EvalGroundTruth

BBOX = np.array([[-5.0, -5.0, -5.0], [25.0, 25.0, 5.0]])
PLANE = np.array([0.0, 0.0, 1.0, 1.0])  # above: z > -1
UP = np.array([0.0, 0.0, 1.0])


def _grid(z: float = 0.0, x_max: float = 20.0) -> np.ndarray:
    x, y = np.meshgrid(np.arange(0.0, x_max + 1e-9, 0.5), np.arange(0.0, 20.0 + 1e-9, 0.5), indexing="ij")
    return np.stack([x.ravel(), y.ravel(), np.full(x.size, z)], axis=1)


def _mask() -> ObsMask:
    mask = np.zeros((31, 31, 11), dtype=bool)  # voxel i covers BBOX[0] + i +- 0.5
    mask[5:26, 5:26, 3:8] = True  # x, y in [0, 20], z in [-2, 2]
    return ObsMask(mask, BBOX, 1.0)


def _write_gt(folder, points: np.ndarray) -> DTUGroundTruth:
    eval_gt = EvalGroundTruth(folder / "stl001_total.ply", folder / "ObsMask1_10.mat", folder / "Plane1.mat")
    write_ply(eval_gt.points, PointCloud(points))
    write_obs_mask(eval_gt.obs_mask, _mask())
    write_plane(eval_gt.plane, PLANE)
    return load_dtu_ground_truth(eval_gt)


@pytest.fixture
def gt(tmp_path) -> DTUGroundTruth:
    return _write_gt(tmp_path, _grid())


N = 41 * 41


def test_cloud_against_itself_scores_zero(gt):
    scores = evaluate_dtu_cloud(gt.points, gt)
    assert scores["pcd/n_reduced"] == N  # spacing 0.5 > 0.2: the reduction keeps everything
    assert scores["pcd/acc"] == scores["pcd/comp"] == scores["pcd/overall"] == 0.0
    assert scores["pcd/precision"] == scores["pcd/recall"] == scores["pcd/fscore"] == 1.0
    assert scores["pcd/n_in_mask"] == scores["pcd/n_acc"] == scores["pcd/n_gt_above"] == scores["pcd/n_comp"] == N
    assert gt.tree is gt.tree  # built once, reused by every evaluation
    timings = {}
    distances = dtu_distances(gt.points[::-1], gt, timings=timings)
    assert sorted(timings) == ["acc", "comp", "gt_tree", "reduce"]
    assert (distances.data == gt.points[::-1][distances.data_index]).all()
    assert dtu_scores(distances) == scores


def test_copy_shifted_along_the_normal_scores_the_shift(gt):
    scores = evaluate_dtu_cloud(gt.points + UP, gt, thresholds=(0.5, 1.5))
    assert scores["pcd/acc"] == pytest.approx(1.0) and scores["pcd/comp"] == pytest.approx(1.0)
    assert scores["pcd/overall"] == pytest.approx(1.0)
    assert scores["pcd/fscore"] == scores["pcd/fscore_0.5"] == 0.0  # plain keys: the first threshold
    assert scores["pcd/precision_1.5"] == scores["pcd/recall_1.5"] == scores["pcd/fscore_1.5"] == 1.0


def test_points_outside_the_mask_are_excluded_from_accuracy(gt):
    shifted = gt.points + UP
    outliers = np.array([[10.0, 10.0, 4.0], [3.0, 3.0, -4.6], [100.0, 0.0, 0.0], [-4.0, 10.0, 0.0], [10.0, 24.0, 1.0]])
    base = evaluate_dtu_cloud(shifted, gt)
    scores = evaluate_dtu_cloud(np.concatenate([shifted, outliers]), gt)
    assert scores["pcd/n_reduced"] == N + len(outliers) and scores["pcd/n_in_mask"] == N
    for key in ("pcd/acc", "pcd/comp", "pcd/precision", "pcd/recall"):
        assert scores[key] == base[key]
    # The same outliers inside a mask that covers them do count.
    gt.obs_mask.mask[:] = True
    assert evaluate_dtu_cloud(np.concatenate([shifted, outliers]), gt)["pcd/acc"] > 1.0


def test_mask_voxels_round_like_matlab():
    obs = _mask()
    # z voxel 7 covers [1.5, 2.5): MATLAB round((2.5 + 5) / 1 + 1) = 9 (half away from zero), 1-based.
    z = np.array([2.4999, 2.5, -2.5, -2.5001])
    points = np.stack([np.full(4, 10.0), np.full(4, 10.0), z], axis=1)
    assert in_obs_mask(points, obs).tolist() == [True, False, True, False]
    # x = -0.5 rounds up into voxel 5 (x = 0), just below into voxel 4; far points are simply outside.
    points = np.array([[-0.5, 10.0, 0.0], [-0.5001, 10.0, 0.0], [-1e6, 0.0, 0.0], [1e6, 1e6, 1e6], [10.0, 10.0, 1e9]])
    assert in_obs_mask(points, obs).tolist() == [True, False, False, False, False]


def test_ground_truth_below_the_plane_is_excluded_from_completeness(tmp_path):
    gt = _write_gt(tmp_path, np.concatenate([_grid(), _grid(z=-3.0), _grid(z=-1.0)]))
    scores = evaluate_dtu_cloud(_grid(), gt)
    assert scores["pcd/n_gt_above"] == N  # z = -1 lies on the plane: P . [x, 1] = 0 is not above
    assert scores["pcd/comp"] == 0.0 and scores["pcd/recall"] == 1.0
    assert above_plane(np.array([[0.0, 0.0, -0.999], [0.0, 0.0, -1.0]]), PLANE).tolist() == [True, False]


def test_accuracy_distances_at_max_dist_are_excluded_not_capped(gt):
    far = _grid(z=1.5)[::100]  # each 1.5 mm above a ground-truth point, inside the mask
    estimate = np.concatenate([gt.points, far])
    k = len(far)
    excluded = evaluate_dtu_cloud(estimate, gt, max_dist=1.5)
    assert excluded["pcd/acc"] == 0.0 and excluded["pcd/n_acc"] == N and excluded["pcd/n_in_mask"] == N + k
    assert excluded["pcd/precision"] == pytest.approx(N / (N + k))  # excluded points still miss tau
    included = evaluate_dtu_cloud(estimate, gt, max_dist=1.6)
    assert included["pcd/acc"] == pytest.approx(1.5 * k / (N + k)) and included["pcd/n_acc"] == N + k


def test_completeness_distances_at_max_dist_are_excluded_and_threshold_is_inclusive(gt):
    # Estimate: the half x <= 10. Per grid row GT points at x - 10 = 0.5, 1.0, 1.5 count, 2.0 and beyond do not.
    scores = evaluate_dtu_cloud(_grid(x_max=10.0), gt, thresholds=(0.5, 0.4999), max_dist=2.0)
    assert scores["pcd/comp"] == pytest.approx(3.0 / 24.0) and scores["pcd/n_comp"] == 41 * 24
    assert scores["pcd/acc"] == 0.0 and scores["pcd/precision"] == 1.0
    recall = 22 / 41  # distance exactly tau counts (<=)
    assert scores["pcd/recall"] == pytest.approx(recall) and scores["pcd/recall_0.4999"] == pytest.approx(21 / 41)
    assert scores["pcd/fscore"] == pytest.approx(2 * recall / (1 + recall))


def test_precision_and_recall_count_distances_up_to_tau_inclusive(gt):
    at_tau = evaluate_dtu_cloud(gt.points + 0.5 * UP, gt, thresholds=(0.5, 0.4999))
    assert at_tau["pcd/precision"] == at_tau["pcd/recall"] == 1.0
    assert at_tau["pcd/precision_0.4999"] == at_tau["pcd/recall_0.4999"] == at_tau["pcd/fscore_0.4999"] == 0.0
    above = evaluate_dtu_cloud(gt.points + 0.5001 * UP, gt)
    assert above["pcd/precision"] == above["pcd/recall"] == above["pcd/fscore"] == 0.0


def test_points_outside_the_maxdistcp_blocks_are_excluded(tmp_path):
    # MaxDistCP only visits blocks of side MaxDist from BB[0]: GT below BB[0] gets MaxDist, i.e. excluded.
    outside = np.array([[-6.0, 10.0, 0.0]])
    gt = _write_gt(tmp_path, np.concatenate([_grid(), outside]))
    scores = evaluate_dtu_cloud(gt.points, gt)
    assert scores["pcd/n_gt_above"] == N + 1 and scores["pcd/n_comp"] == N
    assert scores["pcd/recall"] == pytest.approx(N / (N + 1))


def _matlab_reduce(points: np.ndarray, dst: float, order: np.ndarray) -> np.ndarray:
    """``reducePts_haa`` literally: all-pairs distances, ``rangesearch`` inclusive."""
    dist = np.linalg.norm(points[:, None] - points[None], axis=-1)
    keep = np.ones(len(points), dtype=bool)
    for i in order:
        if keep[i]:
            keep[dist[i] <= dst] = False
            keep[i] = True
    return keep


def test_reduction_keeps_a_min_spacing_and_covers_every_removed_point():
    rng = np.random.default_rng(3)
    points = rng.uniform([0, 0, 0], [2.0, 2.0, 0.3], size=(800, 3))
    points = np.concatenate([points, points[:50]])  # exact duplicates
    keep = reduce_points(points, 0.2)
    assert 50 < keep.sum() < 500
    assert not cKDTree(points[keep]).query_pairs(0.2)  # kept points are more than dst apart
    assert cKDTree(points[keep]).query(points[~keep])[0].max() <= 0.2  # removed ones have a kept one within dst
    order = np.random.default_rng(0).permutation(len(points))
    assert (keep == _matlab_reduce(points, 0.2, order)).all()  # seed 0 is this permutation
    reverse = _matlab_reduce(points, 0.2, order[::-1])
    for chunk in (7, 64, 10_000):  # chunking is invisible
        assert (reduce_points(points, 0.2, order=order[::-1], chunk=chunk) == reverse).all()
    in_order = reduce_points(points, 0.2, seed=None)
    assert (in_order == _matlab_reduce(points, 0.2, np.arange(len(points)))).all()
    assert (reduce_points(points, 0.2, seed=1) != keep).any()  # the order matters


def test_empty_estimate(gt):
    scores = evaluate_dtu_cloud(np.zeros((0, 3)), gt)
    assert math.isnan(scores["pcd/acc"]) and math.isnan(scores["pcd/comp"]) and math.isnan(scores["pcd/overall"])
    assert scores["pcd/precision"] == scores["pcd/recall"] == scores["pcd/fscore"] == 0.0
    assert scores["pcd/n_reduced"] == scores["pcd/n_comp"] == 0 and scores["pcd/n_gt_above"] == N
    nothing_in_mask = evaluate_dtu_cloud(np.array([[100.0, 100.0, 100.0]]), gt)
    assert math.isnan(nothing_in_mask["pcd/acc"]) and nothing_in_mask["pcd/precision"] == 0.0


def test_bad_inputs(gt):
    with pytest.raises(ValueError, match="NaN"):
        evaluate_dtu_cloud(np.array([[0.0, 0.0, np.nan]]), gt)
    with pytest.raises(ValueError, match="obs_mask"):
        load_dtu_ground_truth(EvalGroundTruth())


def test_synthetic_ground_truth_takes_the_same_path(tiny_synthetic):
    root, cfg = tiny_synthetic
    scene = parse_dtu_training_scan(root, cfg.train_scans[0], lights=list(range(cfg.n_lights)))
    gt = load_dtu_ground_truth(scene.eval_gt)
    scores = evaluate_dtu_cloud(gt.points, gt, reduce_spacing=0.0)
    # The generator's mask marks round((p - BB[0]) / Res): every ground-truth point falls in it.
    assert scores["pcd/n_in_mask"] == scores["pcd/n_reduced"] == len(gt.points)
    assert scores["pcd/acc"] == 0.0 and scores["pcd/comp"] == 0.0 and scores["pcd/n_gt_above"] > 0
    reduced = evaluate_dtu_cloud(gt.points, gt)  # a few points closer than 0.2 across voxel borders go
    assert reduced["pcd/n_in_mask"] == reduced["pcd/n_reduced"] > 0.95 * len(gt.points)
    assert reduced["pcd/acc"] == 0.0 and 0.0 < reduced["pcd/comp"] < 0.01

"""A model's test metrics from its scans' results: pooled depth errors, per-scan and mean measures."""

import pytest
import torch

from mvsself.eval.depth_metrics import DepthMetrics
from mvsself.tasks.evaluate import ScanResult, aggregate_scans


def _sums(errors):
    metric = DepthMetrics((1.0,))
    gt = torch.full((1, 1, len(errors)), 100.0)
    metric.update(gt + torch.tensor(errors, dtype=torch.float32).view(1, 1, -1), gt)
    return metric.metric_state


def test_depth_errors_pool_the_views_of_every_rank_and_scores_average_over_scans():
    results = [
        ScanResult("scan1", {"consistent": 0.5}, {"pcd/overall": 1.0, "pcd/n_input": 10}, "dtu"),
        ScanResult("scan2", {"consistent": 0.7, "mask_inside": 0.9}, {"pcd/overall": 3.0}, "dtu"),
        ScanResult("scan3", {"consistent": 0.9}),  # no ground truth: no scores
    ]
    # one rank 3 pixels, the other 1: pooled, not a mean of the ranks' means
    metrics = aggregate_scans(results, [_sums([1.0, 1.0, 1.0]), _sums([-5.0])], thresholds=(1.0,))
    assert metrics["test/depth/abs_err"] == pytest.approx(2.0)
    assert metrics["test/depth/bias"] == pytest.approx(-0.5)
    assert metrics["test/depth/within_1"] == pytest.approx(0.75)
    assert metrics["pcd/overall"] == 2.0 and "pcd/n_input" not in metrics
    assert metrics["gt_free/consistent"] == pytest.approx(0.7)
    assert metrics["gt_free/mask_inside"] == 0.9  # the mean over the scans that have it
    assert metrics["test/scan2/gt_free/mask_inside"] == 0.9 and "test/scan1/gt_free/mask_inside" not in metrics


def test_no_test_view_with_ground_truth_gives_no_depth_metrics():
    empty = DepthMetrics((1.0,)).metric_state
    metrics = aggregate_scans([ScanResult("a", {})], [empty], thresholds=(1.0,))
    assert metrics == {}


def test_a_scan_result_flattens_to_its_own_metric_keys():
    result = ScanResult("scan7", {"consistent": 0.5}, {"tnt/fscore": 0.25, "tnt/n_points": 10}, "tanks")
    assert result.metrics() == {
        "test/scan7/gt_free/consistent": 0.5,
        "test/scan7/tnt/fscore": 0.25,
        "test/scan7/tnt/n_points": 10,
    }
    assert ScanResult("scan8", {}).metrics() == {}


def test_scans_are_scored_by_the_kind_of_ground_truth_they_have(tmp_path):
    from mvsself.tasks.evaluate import cloud_scorer
    from mvsself.types import EvalGroundTruth

    dtu = EvalGroundTruth(points=tmp_path / "stl.ply", obs_mask=tmp_path / "mask.mat", plane=tmp_path / "plane.mat")
    assert cloud_scorer(dtu).kind == "dtu"
    assert cloud_scorer(EvalGroundTruth(tanks=tmp_path)).kind == "tanks"
    assert cloud_scorer(EvalGroundTruth(points=tmp_path / "stl.ply")) is None  # DTU's without its mask: none
    assert cloud_scorer(EvalGroundTruth()) is None

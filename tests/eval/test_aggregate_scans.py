"""A model's test metrics from its scans' results: pooled depth errors, per-scan and mean measures."""

import pytest
import torch

from mvsself.eval.depth_metrics import DepthMetrics
from mvsself.tasks.evaluate import aggregate_scans


def _sums(errors):
    metric = DepthMetrics((1.0,))
    gt = torch.full((1, 1, len(errors)), 100.0)
    metric.update(gt + torch.tensor(errors, dtype=torch.float32).view(1, 1, -1), gt)
    return metric.metric_state


def test_depth_errors_pool_the_views_of_every_rank_and_scores_average_over_scans():
    results = [
        {"scene": "scan1", "gt_free": {"consistent": 0.5}, "scores": {"pcd/overall": 1.0, "pcd/n_input": 10}},
        {"scene": "scan2", "gt_free": {"consistent": 0.7, "mask_inside": 0.9}, "scores": {"pcd/overall": 3.0}},
        {"scene": "scan3", "gt_free": {"consistent": 0.9}, "scores": None},  # no ground truth: no scores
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
    metrics = aggregate_scans([{"scene": "a", "gt_free": {}, "scores": None}], [empty], thresholds=(1.0,))
    assert metrics == {}

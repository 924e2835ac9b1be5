"""Depth metrics: known errors give known means, and shares merge as one."""

import torch

from mvsself.eval.depth_metrics import DepthMetrics, merged_depth_errors


def test_errors_bias_and_thresholds_over_labelled_pixels():
    label = torch.tensor([[[100.0, 200.0, 400.0, 0.0]]])
    depth = torch.tensor([[[101.0, 197.0, 400.0, 55.0]]])  # +1, -3, 0 and an unlabelled pixel
    metric = DepthMetrics((1.0, 2.0))
    metric.update(depth, label)
    m = {k: float(v) for k, v in metric.compute().items()}
    assert m["abs_err"] == 4 / 3 and m["bias"] == -2 / 3
    assert m["rel_err"] == (1 / 100 + 3 / 200) / 3
    assert m["within_1"] == 2 / 3 and m["within_2"] == 2 / 3


def test_shares_merge_to_the_metrics_of_the_whole():
    label, depth = torch.full((2, 3, 3), 50.0), torch.full((2, 3, 3), 50.0)
    depth[0] += 2
    depth[1] -= 1
    whole = DepthMetrics((1.0,))
    whole.update(depth, label)
    shares = []
    for i in range(2):
        part = DepthMetrics((1.0,))
        part.update(depth[i : i + 1], label[i : i + 1])
        shares.append(part.metric_state)
    merged = merged_depth_errors(shares, (1.0,))
    assert merged == {k: float(v) for k, v in whole.compute().items()}
    assert merged["bias"] == 0.5

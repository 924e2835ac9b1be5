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


def test_thresholds_in_depth_intervals_are_named_as_given_and_measured_in_scene_units():
    from types import SimpleNamespace

    from mvsself.eval.depth_metrics import named_as_given, threshold_scale

    label = torch.tensor([[[1000.0, 2000.0, 4000.0]]])
    depth = torch.tensor([[[1010.0, 1970.0, 4000.0]]])  # +10, -30, 0 scene units
    in_intervals = DepthMetrics((1.0, 2.0), scale=10.0)  # intervals of 10 scene units
    in_units = DepthMetrics((10.0, 20.0))
    for metric in (in_intervals, in_units):
        metric.update(depth, label)
    a, b = ({k: float(v) for k, v in m.compute().items()} for m in (in_intervals, in_units))
    assert a["within_1"] == b["within_10"] == 2 / 3 and a["within_2"] == b["within_20"]
    assert a["abs_err"] == b["abs_err"] == 40 / 3 and a["median_bias"] == b["median_bias"]
    assert merged_depth_errors([in_intervals.metric_state], (1.0, 2.0), 10.0) == a
    renamed = named_as_given({"depth/within_10": 0.5, "model_edges/within_20": 0.25, "abs_err": 3.0}, [10, 20], [1, 2])
    assert renamed == {"depth/within_1": 0.5, "model_edges/within_2": 0.25, "abs_err": 3.0}
    views = {v: SimpleNamespace(camera=SimpleNamespace(depth_interval=i)) for v, i in enumerate((2.0, 3.0, 5.0))}
    scene = SimpleNamespace(views=views, pairs={v: [] for v in views})
    assert threshold_scale("scene", [scene]) == 1.0 and threshold_scale("interval", [scene]) == 3.0

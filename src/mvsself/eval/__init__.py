"""Evaluation: depth-map metrics (``depth_metrics``), point-cloud scores (``dtu``, ``tanks``), measures without
ground truth (``gt_free``), fusion of predicted depths (``fusion``), reports, pictures and figures."""

from mvsself.eval.depth_metrics import DepthMetrics, evaluate_depth

__all__ = ["DepthMetrics", "evaluate_depth"]

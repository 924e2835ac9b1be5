"""Evaluation: depth-map metrics (point-cloud scores and reports arrive with the evaluation issue)."""

from mvsself.eval.depth_metrics import DepthMetrics, evaluate_depth

__all__ = ["DepthMetrics", "evaluate_depth"]

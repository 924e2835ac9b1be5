"""Depth error by region: where a model's depths lean, not only how much on average.

A mean over all pixels hides a lean that differs by region: on a scene of large, weakly textured ground and
small textured objects, the ground can improve while the objects get worse. The regions of a test view, from its
ground truth (and the scene's object masks where it has them):

* ``objects`` and ``background``: inside and outside the view's object mask;
* ``edges`` and ``interior``: within ``edge_px`` pixels of a depth discontinuity of the truth (a neighbour
  more than ``edge_jump`` of the depth nearer or farther, or without a depth) and the rest;
* ``silhouettes``: the objects' pixels among the edges (with a mask), where an outline that moves into or out of
  an object shows: a depth edge drawn inside the object gives them the depth behind it.

Each region gets the error of :func:`~mvsself.eval.depth_metrics` (mean absolute error, median of depth - truth:
below 0 nearer the camera, share within each threshold) and its share of the pixels with ground truth.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import scipy.ndimage

from mvsself.eval.depth_metrics import threshold_name

REGIONS = ("objects", "background", "edges", "interior", "silhouettes")
EDGE_JUMP = 0.02  # a depth edge: neighbours more than this share of the depth apart


def depth_edges(gt_depth: np.ndarray, edge_px: int = 2, edge_jump: float = EDGE_JUMP) -> np.ndarray:
    """``(H, W)`` bool: pixels within ``edge_px`` (chessboard distance) of a jump of the truth ``gt_depth`` larger
    than ``edge_jump`` times the depth between 4-neighbours, or of a neighbour without depth (0)."""
    valid = gt_depth > 0
    jump = np.zeros_like(valid)
    for axis in (0, 1):
        a, b = np.moveaxis(gt_depth, axis, 0)[:-1], np.moveaxis(gt_depth, axis, 0)[1:]
        step = (np.abs(a - b) > edge_jump * np.maximum(a, b)) | ((a > 0) != (b > 0))
        np.moveaxis(jump, axis, 0)[:-1] |= step
        np.moveaxis(jump, axis, 0)[1:] |= step
    if edge_px > 0:
        jump = scipy.ndimage.binary_dilation(jump, np.ones((3, 3), bool), iterations=edge_px)
    return jump & valid


def view_regions(
    gt_depth: np.ndarray, object_mask: np.ndarray | None, edge_px: int = 2, edge_jump: float = EDGE_JUMP
) -> dict[str, np.ndarray]:
    """The regions of one view (pixels with ground truth only); ``objects``, ``background`` and ``silhouettes``
    only with a mask."""
    valid = gt_depth > 0
    edges = depth_edges(gt_depth, edge_px, edge_jump)
    regions = {"edges": edges, "interior": valid & ~edges}
    if object_mask is not None:
        regions |= {"objects": valid & object_mask, "background": valid & ~object_mask}
        regions["silhouettes"] = edges & object_mask
    return regions


def region_depth_errors(
    depths: Mapping[int, np.ndarray],
    gt_depths: Mapping[int, np.ndarray],
    masks: Mapping[int, np.ndarray] | None,
    thresholds: Sequence[float],
    edge_px: int = 2,
    edge_jump: float = EDGE_JUMP,
) -> dict[str, float]:
    """``<region>/abs_err``, ``<region>/median_bias``, ``<region>/within_<t>`` and ``<region>/share`` over the
    views of one scan (``depths`` and ``gt_depths``: view -> ``(H, W)``), every pixel with a true depth counted
    as :class:`~mvsself.eval.depth_metrics.DepthMetrics` counts it (the median here is exact, not binned)."""
    residuals: dict[str, list[np.ndarray]] = {r: [] for r in REGIONS}
    totals: dict[str, int] = dict.fromkeys(REGIONS, 0)
    pixels = 0
    for v, gt in gt_depths.items():
        depth = depths[v]
        pixels += int((gt > 0).sum())
        for region, where in view_regions(gt, None if masks is None else masks[v], edge_px, edge_jump).items():
            totals[region] += int(where.sum())
            residuals[region].append((depth - gt)[where])
    out: dict[str, float] = {}
    for region in REGIONS:
        r = np.concatenate(residuals[region]).astype(np.float64) if residuals[region] else np.zeros(0)
        if r.size == 0:
            continue
        out[f"{region}/share"] = totals[region] / pixels
        out[f"{region}/abs_err"] = float(np.abs(r).mean())
        out[f"{region}/median_bias"] = float(np.median(r))
        out |= {f"{region}/{threshold_name(t)}": float((np.abs(r) <= t).mean()) for t in thresholds}
    return out

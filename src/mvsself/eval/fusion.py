"""Test-time fusion: a network's depth maps of a scene -> one filtered, coloured point cloud.

The fusion is the pseudo labels' own (:class:`~mvsself.recon.filter.ConsistencyFilter`); the
reference CVP-MVSNet fused with fusibile (confidence >= 0.8, disparity within 0.13 px in 3 views,
matches averaged, each pixel used once): ``eval.consistency`` in ``conf/eval/default.yaml`` says which is the default.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
import torch

from mvsself.data.dataset import MVSDataset
from mvsself.io.ply import PointCloud
from mvsself.models.batch import predict_views
from mvsself.recon.filter import ConsistencyFilter, FusedView
from mvsself.recon.fuse import view_points
from mvsself.recon.shift import PhotometricShift, ShiftEstimate
from mvsself.types import Camera


@dataclass
class ViewPrediction:
    depth: np.ndarray  # (H, W) scene units
    confidence: np.ndarray  # (H, W) in [0, 1]
    K: np.ndarray  # (3, 3) for H x W
    cam_T_world: np.ndarray  # (4, 4)
    image: np.ndarray  # (H, W, 3) in [0, 1]
    gt_depth: np.ndarray | None = None


def predict_depths(
    net: torch.nn.Module,
    dataset: MVSDataset,
    n_levels: int | None,
    autocast: str | None = None,
    progress: bool = True,
    desc: str = "predict",
    indices: Sequence[int] | None = None,
    num_workers: int | None = None,
) -> dict[str, dict[int, ViewPrediction]]:
    """Every reference view of ``dataset`` (or its samples ``indices``) -> ``{scene: {view: ViewPrediction}}``.

    Everything is held in host memory (about 38 MB a view at 1600x1200): evaluation asks for one scan at a
    time. ``num_workers``: image-loading processes (``None``: :func:`~mvsself.models.batch.loader_workers`).
    """
    out: dict[str, dict[int, ViewPrediction]] = {}
    samples = range(len(dataset)) if indices is None else indices
    loop = predict_views(net, dataset, samples, n_levels, autocast, progress, desc, num_workers=num_workers)
    for sample, result in loop:
        out.setdefault(sample["scene"], {})[int(sample["view_ids"][0])] = ViewPrediction(
            result.depth[0].float().cpu().numpy(),
            result.confidence[0].float().cpu().numpy(),
            sample["intrinsics"][0].double().numpy(),
            sample["extrinsics"][0].double().numpy(),
            # a copy: a view of the sample's images would keep every source image of the sample alive
            np.ascontiguousarray(sample["images"][0].permute(1, 2, 0).numpy()),
            sample["depth"].numpy() if "depth" in sample else None,
        )
    return out


def fused_views(
    views: dict[int, ViewPrediction],
    pairs: dict[int, list[tuple[int, float]]],
    consistency: ConsistencyFilter,
    device: torch.device | str = "cpu",
) -> dict[int, FusedView]:
    """Every view's fused depth and consistent pixels under ``consistency``, checked on ``device`` (none for a
    view without neighbours)."""
    maps = {v: (view.depth, view.K, view.cam_T_world, view.confidence) for v, view in views.items()}
    return consistency.fuse_scene(maps, pairs, device)


def fuse_predictions(
    views: dict[int, ViewPrediction],
    pairs: dict[int, list[tuple[int, float]]],
    consistency: ConsistencyFilter,
    device: torch.device | str = "cpu",
) -> tuple[PointCloud, dict[int, FusedView]]:
    """The fused depths of every view (checked on ``device``) as one coloured cloud (views in order, each
    view's emitted pixels row-major), and each view's :class:`~mvsself.recon.filter.FusedView`."""
    fused = fused_views(views, pairs, consistency, device)
    points = [
        view_points(fused[v].depth, fused[v].emitted, view.K, view.cam_T_world, view.image) for v, view in views.items()
    ]
    if not points:
        return PointCloud(np.zeros((0, 3)), np.zeros((0, 3), np.uint8)), fused
    cloud = PointCloud(np.concatenate([f.points for f in points]), np.concatenate([f.colors for f in points]))
    return cloud, fused


def shifted_views(
    views: dict[int, ViewPrediction],
    pairs: dict[int, list[tuple[int, float]]],
    interval: float,
    shift: PhotometricShift,
    device: torch.device | str = "cpu",
) -> tuple[dict[int, ViewPrediction], ShiftEstimate]:
    """Every view's depth moved by the one shift its scene's photographs agree with best (``shift``, searched
    over its depth ``interval``; the predictions' own images, whatever ``shift.image_set``), and the estimate."""
    cameras = {v: Camera(view.K, view.cam_T_world, 0.0, interval) for v, view in views.items()}
    depths = {v: view.depth for v, view in views.items()}
    images = {v: view.image for v, view in views.items()}
    estimate = shift.estimate(depths, images, cameras, pairs, interval, device)
    delta = np.float32(estimate.shift)
    moved = {
        v: replace(view, depth=np.where(view.depth > 0, view.depth + delta, 0).astype(np.float32))
        for v, view in views.items()
    }
    return moved, estimate

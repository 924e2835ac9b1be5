"""Test-time fusion: a network's depth maps of a scene -> one filtered, coloured point cloud.

The consistency check is the pseudo labels' own (:class:`~mvsself.recon.filter.ConsistencyFilter`);
the reference CVP-MVSNet fusion used confidence >= 0.8 and 3 consistent views.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from tqdm import tqdm

from mvsself.data.dataset import MVSDataset
from mvsself.io.ply import PointCloud
from mvsself.models.batch import inference_mode, predict_sample
from mvsself.recon.filter import ConsistencyFilter
from mvsself.recon.fuse import view_points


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
) -> dict[str, dict[int, ViewPrediction]]:
    """Every reference view of ``dataset`` -> ``{scene: {view: ViewPrediction}}``."""
    out: dict[str, dict[int, ViewPrediction]] = {}
    with inference_mode(net, autocast):
        for i in tqdm(range(len(dataset)), desc=desc, disable=not progress, leave=False):
            sample = dataset[i]
            result = predict_sample(net, sample, n_levels)
            out.setdefault(sample["scene"], {})[int(sample["view_ids"][0])] = ViewPrediction(
                result.depth[0].float().cpu().numpy(),
                result.confidence[0].float().cpu().numpy(),
                sample["intrinsics"][0].double().numpy(),
                sample["extrinsics"][0].double().numpy(),
                sample["images"][0].permute(1, 2, 0).numpy(),
                sample["depth"].numpy() if "depth" in sample else None,
            )
    return out


def fuse_predictions(
    views: dict[int, ViewPrediction], pairs: dict[int, list[tuple[int, float]]], check: ConsistencyFilter
) -> tuple[PointCloud, float]:
    """The consistent depths of every view as one cloud, and the kept share of pixels."""
    maps = {v: (view.depth, view.K, view.cam_T_world, view.confidence) for v, view in views.items()}
    points, colors, kept_total, pixels = [], [], 0, 0
    for v, view in views.items():
        if not check.neighbours(pairs, v, views):
            continue
        kept = check.kept_pixels(v, maps, pairs)
        fused = view_points(view.depth, kept, view.K, view.cam_T_world, view.image)
        points.append(fused.points)
        colors.append(fused.colors)
        kept_total, pixels = kept_total + int(kept.sum()), pixels + kept.size
    if not points:
        return PointCloud(np.zeros((0, 3)), np.zeros((0, 3), np.uint8)), 0.0
    return PointCloud(np.concatenate(points), np.concatenate(colors)), kept_total / max(pixels, 1)

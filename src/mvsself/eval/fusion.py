"""Test-time fusion: a network's depth maps of a scene -> one filtered, coloured point cloud.

The consistency check is the pseudo labels' own (:class:`~mvsself.recon.filter.ConsistencyFilter`);
the reference CVP-MVSNet fusion used confidence >= 0.8 and 3 consistent views.
"""

from __future__ import annotations

from collections.abc import Sequence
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
    indices: Sequence[int] | None = None,
) -> dict[str, dict[int, ViewPrediction]]:
    """Every reference view of ``dataset`` (or its samples ``indices``) -> ``{scene: {view: ViewPrediction}}``."""
    out: dict[str, dict[int, ViewPrediction]] = {}
    samples = range(len(dataset)) if indices is None else indices
    with inference_mode(net, autocast):
        for i in tqdm(samples, desc=desc, disable=not progress, leave=False):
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


def consistent_pixels(
    views: dict[int, ViewPrediction], pairs: dict[int, list[tuple[int, float]]], check: ConsistencyFilter
) -> dict[int, np.ndarray]:
    """``{view: (H, W) bool}``: the pixels whose depth passes ``check`` (none for a view without neighbours)."""
    maps = {v: (view.depth, view.K, view.cam_T_world, view.confidence) for v, view in views.items()}
    return {
        v: check.kept_pixels(v, maps, pairs) if check.neighbours(pairs, v, views) else np.zeros(view.depth.shape, bool)
        for v, view in views.items()
    }


def fuse_predictions(
    views: dict[int, ViewPrediction], pairs: dict[int, list[tuple[int, float]]], check: ConsistencyFilter
) -> tuple[PointCloud, dict[int, np.ndarray]]:
    """The consistent depths of every view as one coloured cloud, and each view's kept pixels."""
    kept = consistent_pixels(views, pairs, check)
    fused = [view_points(view.depth, kept[v], view.K, view.cam_T_world, view.image) for v, view in views.items()]
    if not fused:
        return PointCloud(np.zeros((0, 3)), np.zeros((0, 3), np.uint8)), kept
    cloud = PointCloud(np.concatenate([f.points for f in fused]), np.concatenate([f.colors for f in fused]))
    return cloud, kept

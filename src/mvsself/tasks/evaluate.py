"""Evaluating one model: held-out depth metrics, test-scan depth, fused clouds and DTU scores."""

from __future__ import annotations

import logging
from pathlib import Path

import hydra
import numpy as np
import torch
from omegaconf import DictConfig

from mvsself.data import MVSDataModule
from mvsself.eval import evaluate_depth
from mvsself.eval.depth_metrics import DepthMetrics
from mvsself.eval.dtu import DTUGroundTruth, evaluate_dtu_cloud, load_dtu_ground_truth
from mvsself.eval.fusion import fuse_predictions, predict_depths
from mvsself.io import write_ply
from mvsself.pseudo import levels_for
from mvsself.tasks.stages import held_out_loader

log = logging.getLogger(__name__)


def test_levels(cfg: DictConfig, net: torch.nn.Module, datamodule: MVSDataModule, test_width: int) -> int:
    if cfg.eval.n_levels:
        return int(cfg.eval.n_levels)
    train = datamodule.training_size()
    return levels_for(net.n_levels, train[0], test_width) if train else net.n_levels


def evaluate_model(
    cfg: DictConfig,
    net: torch.nn.Module,
    datamodule: MVSDataModule,
    out_dir: Path,
    name: str,
    gt_cache: dict[str, DTUGroundTruth] | None = None,
) -> dict[str, float]:
    """``depth/...`` on held-out views, ``test/depth/...`` and ``pcd/...`` (mean over scans) on the test split.

    Writes one fused cloud per test scan to ``out_dir/{scan}.ply``.
    """
    gt_cache = {} if gt_cache is None else gt_cache
    metrics: dict[str, float] = {}
    held_out = held_out_loader(datamodule)
    if held_out is not None:
        metrics.update(evaluate_depth(net, held_out, cfg.depth_thresholds, desc=f"{name}: held-out depth"))
    if not datamodule.scenes("test"):
        return metrics
    dataset = datamodule.dataset("test")
    n_levels = test_levels(cfg, net, datamodule, dataset[0]["images"].shape[-1])
    predictions = predict_depths(
        net, dataset, n_levels, cfg.eval.get("autocast"), desc=f"{name}: test views ({n_levels} levels)"
    )
    depth_metric = DepthMetrics(cfg.depth_thresholds)
    check = hydra.utils.instantiate(cfg.eval.fusion)
    scores: list[dict[str, float]] = []
    for scene in datamodule.scenes("test"):
        views = predictions.get(scene.name, {})
        for view in views.values():
            if view.gt_depth is not None:
                depth_metric.update(torch.from_numpy(view.depth)[None], torch.from_numpy(view.gt_depth)[None])
        cloud, kept = fuse_predictions(views, scene.pairs, check)
        write_ply(out_dir / f"{scene.name}.ply", cloud)
        metrics[f"test/{scene.name}/fused_fraction"] = kept
        gt = scene.eval_gt
        if gt.points is None or gt.obs_mask is None or gt.plane is None:
            continue
        if str(gt.points) not in gt_cache:
            gt_cache[str(gt.points)] = load_dtu_ground_truth(gt)
        scene_scores = evaluate_dtu_cloud(
            cloud.points,
            gt_cache[str(gt.points)],
            thresholds=cfg.eval.pcd_thresholds,
            reduce_spacing=cfg.eval.reduce_spacing,
            max_dist=cfg.eval.max_dist,
        )
        scores.append(scene_scores)
        log.info(
            "%s %s: acc %.3f comp %.3f overall %.3f",
            name,
            scene.name,
            *(scene_scores[k] for k in ("pcd/acc", "pcd/comp", "pcd/overall")),
        )
    if depth_metric.update_count:
        metrics.update({f"test/depth/{k}": float(v) for k, v in depth_metric.compute().items()})
    if scores:
        for key in scores[0]:
            if not key.startswith("pcd/n_"):
                metrics[key] = float(np.nanmean([s[key] for s in scores]))
    return metrics

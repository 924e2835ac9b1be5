"""Evaluating one model: held-out depth metrics, test-scan depth, fused clouds and DTU scores."""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import hydra
import numpy as np
import torch
from omegaconf import DictConfig, open_dict

from mvsself import dist
from mvsself.data import MVSDataModule, MVSDataset
from mvsself.eval.depth_metrics import DepthMetrics, merged_depth_errors, named_as_given, threshold_scale
from mvsself.eval.dtu import DTUGroundTruth, evaluate_dtu_cloud, load_dtu_ground_truth
from mvsself.eval.fusion import ViewPrediction, fuse_predictions, predict_depths, shifted_views
from mvsself.eval.gt_free import (
    consistent_fractions,
    mask_agreement,
    point_origins,
    resize_mask,
    scene_photometric_errors,
)
from mvsself.eval.pictures import (
    cloud_picture,
    confidence_picture,
    depth_picture,
    display_range,
    error_picture,
    side_by_side,
)
from mvsself.eval.regions import region_depth_errors
from mvsself.eval.report import write_pipeline_report
from mvsself.eval.tanks import evaluate_tanks_cloud, load_tanks_ground_truth, read_log_trajectory
from mvsself.io import read_mask, write_image, write_pfm, write_ply
from mvsself.io.ply import PointCloud
from mvsself.params import scene_interval
from mvsself.pseudo import inference_levels
from mvsself.pseudo.stages import for_scene
from mvsself.recon.filter import FusedView
from mvsself.tasks.building import build_net, build_unseen_datamodule
from mvsself.tasks.held_out import evaluate_held_out
from mvsself.tasks.inputs import check_inputs
from mvsself.tasks.launching import join_launch, prepare_data
from mvsself.types import EvalGroundTruth, Scene

log = logging.getLogger(__name__)


def write_maps(folder: Path, views: dict[int, ViewPrediction], max_error: float) -> None:
    """Depth and confidence PFMs of every view, and PNGs of them and of the error where there is ground truth."""
    for v, view in views.items():
        stem = folder / f"{v:08d}"
        write_pfm(f"{stem}_depth.pfm", view.depth)
        write_pfm(f"{stem}_conf.pfm", view.confidence)
        reference = view.gt_depth if view.gt_depth is not None else view.depth
        write_image(f"{stem}_depth.png", depth_picture(view.depth, display_range(reference)))
        write_image(f"{stem}_conf.png", confidence_picture(view.confidence))
        if view.gt_depth is not None:
            write_image(f"{stem}_error.png", error_picture(view.depth, view.gt_depth, max_error))


def scene_masks(scene: Scene, views: dict[int, ViewPrediction]) -> dict[int, np.ndarray] | None:
    """The object masks of the predicted views at the predictions' size, if every view has one.

    A mask may be at any size of its image's aspect ratio; it is area-resized to the prediction."""
    if not views or any(scene.views[v].mask is None for v in views):
        return None
    return {
        v: resize_mask(read_mask(scene.views[v].mask, scene.views[v].camera.image_size), view.depth.shape)
        for v, view in views.items()
    }


def gt_free_measures(
    cloud: PointCloud,
    fused: dict[int, FusedView],
    views: dict[int, ViewPrediction],
    pairs: dict,
    masks: dict[int, np.ndarray] | None,
    photo_sources: int,
    device: torch.device | str = "cpu",
) -> dict[str, float]:
    """``eval/gt_free.py``'s measures of one scan (computed on ``device``): consistency, photometric error,
    mask agreement."""
    out = consistent_fractions({v: f.consistent for v, f in fused.items()}, masks)
    out |= scene_photometric_errors(views, pairs, photo_sources, masks, device=device)
    if masks is not None:
        origins = point_origins({v: f.emitted for v, f in fused.items()}, views, masks)
        out |= mask_agreement(cloud.points, views, masks, origins, device=device)
    return out


def write_cloud_pictures(folder: Path, scene: str, cloud: PointCloud, views: dict[int, ViewPrediction], cfg) -> None:
    """The fused cloud seen from the cameras of ``cfg.cloud_views`` (indices into the sorted views)."""
    ordered = sorted(views)
    for index in (cfg.cloud_views or []) if ordered else []:
        v = ordered[index % len(ordered)]
        view = views[v]
        size = (view.depth.shape[1], view.depth.shape[0])
        picture = cloud_picture(cloud.points, cloud.colors, view.K, view.cam_T_world, size, cfg.cloud_radius)
        write_image(
            folder / f"{scene}_cloud_{v:08d}.png", side_by_side([view.image, picture], ["photo", "fused cloud"])
        )


def evaluate_model(
    cfg: DictConfig,
    net: torch.nn.Module,
    datamodule: MVSDataModule,
    out_dir: Path,
    name: str,
    gt_cache: dict[str, DTUGroundTruth] | None = None,
) -> dict[str, float]:
    """``depth/...`` on held-out views, ``test/depth/...``, ``pcd/...`` and ``gt_free/...`` (means over
    scans) on the test split.

    Writes one fused cloud per test scan to ``out_dir/{scan}.ply`` with pictures of it
    (``{scan}_cloud_<view>.png``), and the test views' depth and confidence maps (PFM and PNG,
    with error PNGs against ground truth) to ``out_dir/maps/{scan}/``. The test scans are predicted,
    fused, scored and freed one at a time (host memory holds one scan's maps, whatever the test set).
    Under DDP each rank evaluates its share of the held-out views and whole test scans (fusion needs
    all of a scan's views), and every rank returns the metrics of all of them. ``gt_cache`` keeps loaded
    DTU ground truth for later calls, up to ``eval.gt_cache_gib``.
    """
    gt_cache = {} if gt_cache is None else gt_cache
    metrics = held_out_depth(cfg, net, datamodule, f"{name}: held-out depth")  # net ready for the test scans too
    if not datamodule.scenes("test"):
        return metrics
    parts = dist.gather(lambda: _score_my_scans(cfg, net, datamodule, out_dir, name, gt_cache))
    results = [result for scans, _ in parts for result in scans]
    scale = depth_threshold_scale(cfg, datamodule.scenes("test"))
    return metrics | aggregate_scans(results, [sums for _, sums in parts], cfg.depth_thresholds, scale)


def depth_threshold_scale(cfg: DictConfig, scenes: list[Scene]) -> float:
    """Scene units per unit of ``depth_thresholds`` over ``scenes``: 1, or with ``depth_thresholds_unit:
    interval`` their cameras' depth interval (:func:`~mvsself.eval.depth_metrics.threshold_scale`)."""
    return threshold_scale(cfg.get("depth_thresholds_unit", "scene"), scenes)


def held_out_depth(
    cfg: DictConfig, net: torch.nn.Module, datamodule: MVSDataModule, desc: str, trainer=None
) -> dict[str, float]:
    """:func:`~mvsself.tasks.held_out.evaluate_held_out` with ``depth_thresholds`` in ``depth_thresholds_unit``:
    given in depth intervals, measured at their values in the held-out scenes' units and named as given."""
    scenes = datamodule.scenes("val")
    if cfg.get("depth_thresholds_unit", "scene") == "scene" or not scenes:
        return evaluate_held_out(cfg, net, datamodule, desc, trainer)
    scale = depth_threshold_scale(cfg, scenes)
    resolved = [float(t) * scale for t in cfg.depth_thresholds]
    in_scene_units = cfg.copy()
    with open_dict(in_scene_units):
        in_scene_units.depth_thresholds = resolved
    metrics = evaluate_held_out(in_scene_units, net, datamodule, desc, trainer)
    return named_as_given(metrics, resolved, cfg.depth_thresholds)


def _score_my_scans(
    cfg: DictConfig,
    net: torch.nn.Module,
    datamodule: MVSDataModule,
    out_dir: Path,
    name: str,
    gt_cache: dict[str, DTUGroundTruth],
) -> tuple[list[ScanResult], dict]:
    """This rank's share of the test scans, one scan at a time: each scan's result (see
    :func:`_evaluate_scan`) and the sums of the test views' depth errors."""
    dataset = datamodule.dataset("test", **({"image_size": cfg.eval.image_size} if cfg.eval.image_size else {}))
    n_levels = inference_levels(net, datamodule, dataset[0]["images"].shape[-1], cfg.eval.n_levels)
    depth_metric = DepthMetrics(cfg.depth_thresholds, depth_threshold_scale(cfg, datamodule.scenes("test")))
    results = [
        _predict_and_evaluate_scan(cfg, net, dataset, n_levels, scene, depth_metric, out_dir, name, gt_cache)
        for scene in dist.shard(datamodule.scenes("test"))
    ]
    return results, depth_metric.metric_state


def _predict_and_evaluate_scan(
    cfg: DictConfig,
    net: torch.nn.Module,
    dataset: MVSDataset,
    n_levels: int,
    scene: Scene,
    depth_metric: DepthMetrics,
    out_dir: Path,
    name: str,
    gt_cache: dict[str, DTUGroundTruth],
) -> ScanResult:
    """One test scan's views predicted, their depth errors added to ``depth_metric``, the scan evaluated
    (:func:`_evaluate_scan`, on the network's device); its maps are freed on return."""
    mine = [i for i, key in enumerate(dataset.keys) if dataset.scenes[key.scene].name == scene.name]
    desc = f"{name}: {scene.name} test views ({n_levels} levels)"
    autocast, workers = cfg.eval.get("autocast"), cfg.eval.get("num_workers")
    predictions = predict_depths(
        net, dataset, n_levels, autocast, progress=dist.rank() == 0, desc=desc, indices=mine, num_workers=workers
    )
    views = predictions.get(scene.name, {})
    device = next(net.parameters()).device
    measured = {}
    if cfg.eval.get("shift") and views:
        interval = scene_interval(scene.views[v].camera for v in views)
        views, estimate = shifted_views(
            views, scene.pairs, interval, hydra.utils.instantiate(cfg.eval.shift_search), device
        )
        measured["shift"] = estimate.shift
        log.info("%s: %s's depths shifted by %+.3f along the rays (eval.shift)", scene.name, name, estimate.shift)
    for view in views.values():
        if view.gt_depth is not None:
            depth_metric.update(torch.from_numpy(view.depth)[None], torch.from_numpy(view.gt_depth)[None])
    return _evaluate_scan(cfg, scene, views, out_dir, name, gt_cache, device, measured)


@dataclass(frozen=True)
class ScanResult:
    """One test scan's evaluation: its measures without ground truth (``eval/gt_free.py``) and its fused cloud's
    scores against the scan's ground truth, of the kind ``ground_truth`` (``None``, without scores: the scan has
    none that a :data:`CLOUD_SCORERS` entry scores)."""

    scene: str
    gt_free: dict[str, float]
    scores: dict[str, float] | None = None
    ground_truth: str | None = None
    regions: dict[str, float] | None = None  # the depth error by region (eval/regions.py), with true depths

    def metrics(self) -> dict[str, float]:
        """The scan's own entries of a model's metrics: ``test/<scan>/gt_free/...``, ``test/<scan>/<score>``
        (``test/<scan>/pcd/...``, ``test/<scan>/tnt/...``) and ``test/<scan>/regions/...``."""
        out = {f"test/{self.scene}/gt_free/{k}": v for k, v in self.gt_free.items()}
        out |= {f"test/{self.scene}/regions/{k}": v for k, v in (self.regions or {}).items()}
        return out | {f"test/{self.scene}/{k}": v for k, v in (self.scores or {}).items()}


def aggregate_scans(
    results: list[ScanResult], depth_sums: list[dict], thresholds, scale: float = 1.0
) -> dict[str, float]:
    """The metrics of a model over all test scans from each scan's result and each rank's depth-error sums (their
    thresholds in units of ``scale`` scene units, :func:`depth_threshold_scale`):
    ``test/depth/...`` (pooled over views), each scan's own (:meth:`ScanResult.metrics`), and the scores and
    ``gt_free/...`` measures as means over the scans that have them (counts ``*/n_*`` are not averaged)."""
    metrics: dict[str, float] = {}
    if any(sums["count"] > 0 for sums in depth_sums):
        merged = merged_depth_errors(depth_sums, thresholds, scale)
        metrics.update({f"test/depth/{k}": v for k, v in merged.items()})
    for result in results:
        metrics |= result.metrics()
    scores = [result.scores for result in results if result.scores is not None]
    for key in sorted({k for s in scores for k in s}):
        if not key.startswith(("pcd/n_", "tnt/n_")):
            metrics[key] = float(np.nanmean([s.get(key, np.nan) for s in scores]))
    for group, parts in (
        ("gt_free", [r.gt_free for r in results]),
        ("test/regions", [r.regions or {} for r in results]),
    ):
        for key in sorted({k for m in parts for k in m}):
            metrics[f"{group}/{key}"] = float(np.nanmean([m.get(key, np.nan) for m in parts]))
    return metrics


def _evaluate_scan(
    cfg: DictConfig,
    scene: Scene,
    views: dict[int, ViewPrediction],
    out_dir: Path,
    name: str,
    gt_cache: dict[str, DTUGroundTruth],
    device: torch.device | str = "cpu",
    measured: dict[str, float] | None = None,
) -> ScanResult:
    """One test scan's maps, fused cloud and pictures written; its GT-free measures (with ``measured``, those
    taken before, e.g. the test-time shift) and its scores against the ground truth it has
    (:func:`cloud_scorer`). Fusion and the GT-free measures run on ``device``."""
    scale = depth_threshold_scale(cfg, [scene])
    write_maps(out_dir / "maps" / scene.name, views, max(cfg.depth_thresholds) * scale)
    consistency = for_scene(hydra.utils.instantiate(cfg.eval.consistency), scene)  # r_max in this scan's units
    cloud, fused = fuse_predictions(views, scene.pairs, consistency, device)
    write_ply(out_dir / f"{scene.name}.ply", cloud)
    write_cloud_pictures(out_dir, scene.name, cloud, views, cfg.eval)
    masks = scene_masks(scene, views)
    measures = (measured or {}) | gt_free_measures(
        cloud, fused, views, scene.pairs, masks, cfg.eval.photo_sources, device
    )
    truths = {v: view.gt_depth for v, view in views.items() if view.gt_depth is not None}
    regions = None
    if truths:
        depths = {v: views[v].depth for v in truths}
        resolved = [float(t) * scale for t in cfg.depth_thresholds]
        regions = region_depth_errors(depths, truths, masks and {v: masks[v] for v in truths}, resolved)
        regions = named_as_given(regions, resolved, cfg.depth_thresholds)
    scorer = cloud_scorer(scene.eval_gt)
    if scorer is None:
        return ScanResult(scene.name, measures, regions=regions)
    scores = scorer.score(cloud.points, scene, cfg.eval, gt_cache, name)
    return ScanResult(scene.name, measures, scores, scorer.kind, regions)


@dataclass(frozen=True)
class CloudScorer:
    """Scores a scan's fused cloud against one kind of ground truth: ``applies`` says whether a scan's
    ground truth is of that kind, ``score(points, scene, cfg.eval, gt_cache, model name)`` gives the scores."""

    kind: str
    applies: Callable[[EvalGroundTruth], bool]
    score: Callable[[np.ndarray, Scene, DictConfig, dict, str], dict[str, float]]


def _score_tanks(points: np.ndarray, scene: Scene, cfg: DictConfig, gt_cache: dict, name: str) -> dict[str, float]:
    gt = scene.eval_gt
    tanks_gt = load_tanks_ground_truth(gt.tanks, scene.name)
    world_T_cam = read_log_trajectory(gt.trajectory) if gt.trajectory is not None else None
    if world_T_cam is not None:
        log.info("%s %s: aligning by the trajectory %s", name, scene.name, gt.trajectory)
    scores = evaluate_tanks_cloud(points, tanks_gt, threshold=cfg.tanks_threshold, world_T_cam=world_T_cam)
    log.info("%s %s: T&T f-score %.4f", name, scene.name, scores["tnt/fscore"])
    return scores


def _score_dtu(points: np.ndarray, scene: Scene, cfg: DictConfig, gt_cache: dict, name: str) -> dict[str, float]:
    scores = evaluate_dtu_cloud(
        points,
        cached_dtu_ground_truth(scene.eval_gt, gt_cache, cfg.get("gt_cache_gib")),
        thresholds=cfg.pcd_thresholds,
        reduce_spacing=cfg.reduce_spacing,
        max_dist=cfg.max_dist,
    )
    log.info(
        "%s %s: acc %.3f comp %.3f overall %.3f",
        name,
        scene.name,
        *(scores[k] for k in ("pcd/acc", "pcd/comp", "pcd/overall")),
    )
    return scores


# in order of preference: the first whose ground truth a scan has scores it
CLOUD_SCORERS = (
    CloudScorer("tanks", lambda gt: gt.tanks is not None, _score_tanks),
    CloudScorer("dtu", lambda gt: all(p is not None for p in (gt.points, gt.obs_mask, gt.plane)), _score_dtu),
)


def cloud_scorer(gt: EvalGroundTruth) -> CloudScorer | None:
    """The :data:`CLOUD_SCORERS` entry for the ground truth ``gt``, ``None`` where it has none they score."""
    return next((scorer for scorer in CLOUD_SCORERS if scorer.applies(gt)), None)


def ground_truth_bytes(gt: DTUGroundTruth) -> int:
    """About the host memory of a loaded DTU ground truth: its points, their KD-tree (a copy and indices)
    and the observability mask."""
    return 3 * gt.points.nbytes + gt.obs_mask.mask.nbytes


def cached_dtu_ground_truth(
    eval_gt: EvalGroundTruth, cache: dict[str, DTUGroundTruth], max_gib: float | None
) -> DTUGroundTruth:
    """The DTU ground truth of ``eval_gt`` from ``cache``, else loaded and kept there while everything kept
    stays within ``max_gib`` GiB (``None``: no limit). Nothing is dropped to make room: the pipeline scores
    the scans in the same order at every stage, where a least-recently-used cache would never hit."""
    key = str(eval_gt.points)
    if key in cache:
        return cache[key]
    gt = load_dtu_ground_truth(eval_gt)
    held = sum(ground_truth_bytes(g) for g in cache.values())
    if max_gib is None or held + ground_truth_bytes(gt) <= max_gib * 2**30:
        cache[key] = gt
    return gt


def evaluate(cfg: DictConfig, run_dir: Path, metrics: dict) -> None:
    """task=eval: the checkpoint ``ckpt`` over the held-out and test splits (and ``eval.unseen``'s scene, metrics
    ``unseen/...``); ``report.md`` and pictures."""
    if not cfg.ckpt:
        raise ValueError("task=eval evaluates a checkpoint: give ckpt=PATH (a Lightning or weights file)")
    check_inputs(cfg, [cfg.ckpt], evaluation=True)
    datamodule = prepare_data(cfg, metrics)
    join_launch(cfg)  # under torchrun: each process its share of the views and scans
    net = build_net(cfg, ckpt=cfg.ckpt)
    result = evaluate_model(cfg, net, datamodule, run_dir / "eval", "eval")
    unseen = build_unseen_datamodule(cfg, datamodule.training_size())
    if unseen is not None:  # the scene that no training scan resembles (eval.unseen), as the pipeline scores it
        prepare_data(cfg, {}, unseen)
        scored = evaluate_model(cfg, net, unseen, run_dir / "eval" / "unseen", "eval (unseen)")
        result |= {f"unseen/{k}": v for k, v in scored.items()}
    metrics.update(result)
    stage = {f"eval/{k}": v for k, v in result.items()}
    dist.on_rank_zero(
        lambda: write_pipeline_report(run_dir, stage, ["eval"], 0, cfg.depth_thresholds, {"eval": run_dir / "eval"})
    )

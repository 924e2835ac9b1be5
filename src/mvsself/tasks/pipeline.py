"""task=pipeline (the default): the whole self-supervised method, end to end.

data (generated if missing) -> unsupervised initialisation -> T outer iterations of pseudo labels
and self-training -> evaluation of every stage's model. Metrics are prefixed by the stage
(``init/...``, ``iter<k>/...``); ``report.md`` tabulates them as the paper's iteration table.
Rerunning into the same folder (``hydra.run.dir=...``) resumes: a finished initialisation is
kept, self-training continues from its last checkpoint and pseudo-label rounds from their manifests,
and a stage's evaluation is reused when its weights, model, data and evaluation settings are unchanged.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path

import hydra
import torch
from omegaconf import DictConfig, OmegaConf

from mvsself import dist
from mvsself.data.datamodules import MVSDataModule
from mvsself.eval.report import write_pipeline_report
from mvsself.io import atomic_write
from mvsself.models import load_weights
from mvsself.models.checkpoint import weights_path
from mvsself.pseudo.labeler import weights_fingerprint
from mvsself.tasks.building import build_unseen_datamodule
from mvsself.tasks.evaluate import evaluate_model
from mvsself.tasks.inputs import check_inputs
from mvsself.tasks.launching import prepare_data
from mvsself.tasks.self_train import self_train_from
from mvsself.tasks.train import train_unsup_from

log = logging.getLogger(__name__)


def pipeline(cfg: DictConfig, run_dir: Path, metrics: dict) -> None:
    checkpoints = run_dir / "checkpoints"
    init_ckpt = weights_path(checkpoints / "unsup_final.pt")
    kept = init_ckpt.is_file()  # a rerun: the initialisation is kept, and ckpt not read
    check_inputs(cfg, [init_ckpt if kept else cfg.ckpt], pseudo_labels=True, evaluation=True)
    start = time.perf_counter()
    if kept:
        log.info("unsupervised initialisation: found %s, not retraining", init_ckpt)
    else:
        init: dict = {}
        train_unsup_from(cfg, run_dir, init, cfg.ckpt or None, evaluate=False)  # the evaluation below scores it
        metrics.update({k if k.startswith(("data/", "time/")) else f"init/{k}": v for k, v in init.items()})
    metrics["time/init_s"] = time.perf_counter() - start

    start = time.perf_counter()
    trained: dict = {}
    self_train_from(cfg, run_dir, trained, init_ckpt, evaluate=False)
    metrics.update({k: v for k, v in trained.items() if k.startswith(("pseudo/", "time/"))})
    metrics["time/self_train_s"] = time.perf_counter() - start

    iterations = {f"iter{k}": weights_path(checkpoints / f"iter{k}.pt") for k in range(1, cfg.pseudo.rounds + 1)}
    stages = {"init": init_ckpt} | iterations
    evaluate_stages(cfg, stages, run_dir, metrics)

    def report() -> None:
        path = write_pipeline_report(run_dir, metrics, list(stages), cfg.pseudo.rounds, cfg.depth_thresholds)
        log.info("report: %s\n%s", path, path.read_text())

    dist.on_rank_zero(report)


NOT_RESULTS = ("num_workers", "gt_cache_gib", "unseen")  # the unseen scene: its own identity


def evaluate_stages(cfg: DictConfig, stages: dict[str, Path], run_dir: Path, metrics: dict) -> None:
    """Every stage's weights scored into ``run_dir/eval/<stage>`` (:func:`evaluate_stage`), metrics prefixed by
    the stage's name, and ``time/eval_s``; the test scans' ground truth is loaded once for all of them. Where
    ``eval.unseen`` names a scene (:func:`~mvsself.tasks.building.build_unseen_datamodule`), each stage is also
    scored on it, into ``eval/<stage>/unseen``, metrics ``<stage>/unseen/...``, and ``time/eval_unseen_s``."""
    start = time.perf_counter()
    datamodule = prepare_data(cfg, {})
    gt_cache: dict = {}
    nets = {}
    for name, path in stages.items():
        nets[name] = hydra.utils.instantiate(cfg.model)
        load_weights(nets[name], path)
        result = evaluate_stage(cfg, nets[name], datamodule, run_dir / "eval" / name, name, gt_cache)
        metrics.update({f"{name}/{k}": v for k, v in result.items()})
    metrics["time/eval_s"] = time.perf_counter() - start
    unseen = build_unseen_datamodule(cfg, datamodule.training_size())
    if unseen is None:
        return
    start = time.perf_counter()
    prepare_data(cfg, {}, unseen)
    for name, net in nets.items():
        out_dir = run_dir / "eval" / name / "unseen"
        result = evaluate_stage(cfg, net, unseen, out_dir, f"{name} (unseen)", gt_cache, cfg.eval.unseen)
        metrics.update({f"{name}/unseen/{k}": v for k, v in result.items()})
    metrics["time/eval_unseen_s"] = time.perf_counter() - start


def evaluate_stage(
    cfg: DictConfig,
    net: torch.nn.Module,
    datamodule: MVSDataModule,
    out_dir: Path,
    name: str,
    gt_cache: dict,
    scene: DictConfig | None = None,
) -> dict[str, float]:
    """``evaluate_model``, or the metrics ``out_dir/metrics.json`` kept from an evaluation of the same weights,
    model, data and evaluation settings (a resumed or extended run does not evaluate a finished stage again);
    ``scene``: what the data module holds beyond ``cfg.data`` (``eval.unseen``'s scene)."""
    identity = {
        "weights": weights_fingerprint(net),
        "model": OmegaConf.to_container(cfg.model, resolve=True),
        "data": OmegaConf.to_container(cfg.data, resolve=True),
        **({"scene": OmegaConf.to_container(scene, resolve=True)} if scene is not None else {}),
        # without the settings that cannot change a result (loading processes, the ground truth's cache)
        "eval": {k: v for k, v in OmegaConf.to_container(cfg.eval, resolve=True).items() if k not in NOT_RESULTS},
        "depth_thresholds": list(cfg.depth_thresholds),
    }
    done = out_dir / "metrics.json"
    if done.is_file():
        saved = json.loads(done.read_text())
        if saved.get("identity") == identity:
            log.info("%s: evaluated before with these weights and settings, metrics from %s", name, done)
            return saved["metrics"]
    result = evaluate_model(cfg, net, datamodule, out_dir, name, gt_cache)

    def keep() -> None:
        with atomic_write(done, "w") as f:
            json.dump({"identity": identity, "metrics": result}, f, indent=2, default=float)

    dist.on_rank_zero(keep)
    return result

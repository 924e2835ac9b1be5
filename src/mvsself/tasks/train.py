"""task=train_unsup: unsupervised initialisation of the backbone on the configured data."""

from __future__ import annotations

import logging
from pathlib import Path

import hydra
import torch
from omegaconf import DictConfig

from mvsself.models import load_weights
from mvsself.systems import UnsupervisedMVSModule
from mvsself.tasks.stages import build_trainer, evaluate_held_out, prepare_data, save_weights

log = logging.getLogger(__name__)


def build_net(cfg: DictConfig) -> torch.nn.Module:
    net = hydra.utils.instantiate(cfg.model)
    if cfg.ckpt:
        load_weights(net, cfg.ckpt)
        log.info("starting from %s", cfg.ckpt)
    return net


def train_unsup(cfg: DictConfig, run_dir: Path, metrics: dict, evaluate_after: bool = True) -> None:
    datamodule = prepare_data(cfg, metrics)
    net = build_net(cfg)
    before = evaluate_held_out(cfg, net, datamodule, "held-out views, untrained")
    metrics.update({f"before/{k}": v for k, v in before.items()})
    module = UnsupervisedMVSModule(
        net,
        hydra.utils.instantiate(cfg.loss),
        optimizer=hydra.utils.instantiate(cfg.optim.optimizer),
        scheduler=hydra.utils.instantiate(cfg.optim.scheduler) if cfg.optim.get("scheduler") else None,
        depth_thresholds=cfg.depth_thresholds,
        on_nonfinite=cfg.on_nonfinite_loss,
    )
    trainer = build_trainer(cfg, stage="unsup")
    trainer.fit(module, datamodule=datamodule)
    save_weights(net, run_dir / "checkpoints" / "unsup_final.ckpt", "unsup")
    if evaluate_after:  # after fit: under DDP each rank its share of the views
        metrics.update(evaluate_held_out(cfg, net, datamodule, "held-out views, trained"))

"""task=train_unsup: unsupervised initialisation of the backbone on the configured data."""

from __future__ import annotations

import logging
from pathlib import Path

import hydra
import torch
from omegaconf import DictConfig

from mvsself.models import load_weights
from mvsself.systems.base import MVSModule
from mvsself.tasks.stages import build_trainer, evaluate_held_out, prepare_data, save_weights

log = logging.getLogger(__name__)


def build_net(cfg: DictConfig) -> torch.nn.Module:
    """The configured backbone, with ``cfg.ckpt``'s weights if one is given."""
    return _from_ckpt(cfg, hydra.utils.instantiate(cfg.model))


def build_system(cfg: DictConfig, name: str, **overrides) -> MVSModule:
    """The LightningModule ``cfg.system.<name>`` (``overrides`` merge into its node), its network loaded
    from ``cfg.ckpt`` if one is given."""
    module = hydra.utils.instantiate(cfg.system[name], **overrides)
    _from_ckpt(cfg, module.net)
    return module


def _from_ckpt(cfg: DictConfig, net: torch.nn.Module) -> torch.nn.Module:
    if cfg.ckpt:
        load_weights(net, cfg.ckpt)
        log.info("starting from %s", cfg.ckpt)
    return net


def train_unsup(cfg: DictConfig, run_dir: Path, metrics: dict, evaluate: bool = True) -> None:
    """``evaluate``: the held-out error before and after training. The pipeline turns it off: it scores every
    stage's model after training, and no report shows an untrained network's error."""
    datamodule = prepare_data(cfg, metrics)
    module = build_system(cfg, "unsupervised")
    net = module.net
    if evaluate:
        before = evaluate_held_out(cfg, net, datamodule, "held-out views, untrained")
        metrics.update({f"before/{k}": v for k, v in before.items()})
    trainer = build_trainer(cfg, stage="unsup")
    trainer.fit(module, datamodule=datamodule)
    save_weights(net, run_dir / "checkpoints" / "unsup_final.pt", "unsup")
    if evaluate:  # after fit: under DDP each rank its share of the views
        metrics.update(evaluate_held_out(cfg, net, datamodule, "held-out views, trained", trainer))

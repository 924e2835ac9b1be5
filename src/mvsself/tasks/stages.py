"""Pieces the tasks share."""

from __future__ import annotations

from collections.abc import Sequence

import hydra
import lightning as L
from omegaconf import DictConfig

from mvsself.data import MVSDataModule


def build_datamodule(cfg: DictConfig) -> MVSDataModule:
    return hydra.utils.instantiate(cfg.data, _convert_="all")


def held_out_loader(datamodule: MVSDataModule):
    """The validation split's loader when it has ground truth (for metrics only), else ``None``."""
    if datamodule.depth_source["val"] != "gt" or not datamodule.scenes("val"):
        return None
    return datamodule.val_dataloader()


def build_trainer(cfg: DictConfig, stage: str, extra_callbacks: Sequence = (), **overrides) -> L.Trainer:
    """The configured Trainer with its callbacks and loggers; checkpoints and logs are named by stage.

    ``overrides`` replace trainer settings for this stage (self-training counts epochs, not steps).
    """
    callbacks = list(extra_callbacks)
    for name, node in (cfg.get("callbacks") or {}).items():
        callback = hydra.utils.instantiate(node)
        if name == "model_checkpoint":
            callback.filename = f"{stage}-{{epoch:02d}}-{{step}}"
            callback.CHECKPOINT_NAME_LAST = f"{stage}-last"
        callbacks.append(callback)
    loggers = [hydra.utils.instantiate(node, version=stage) for node in (cfg.get("logger") or {}).values()]
    return hydra.utils.instantiate(cfg.trainer, callbacks=callbacks, logger=loggers or False, **overrides)


def prepare_data(cfg: DictConfig, metrics: dict) -> MVSDataModule:
    """Instantiate the data and let it prepare itself (the synthetic data generates if missing)."""
    datamodule = build_datamodule(cfg)
    metrics.update(datamodule.prepare_data() or {})
    return datamodule

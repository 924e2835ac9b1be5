"""The parts of a run built from its config: the data module, the network and its LightningModule (with the
weights they start from), the Trainer with its callbacks and loggers."""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path

import hydra
import lightning as L
import torch
from omegaconf import DictConfig, OmegaConf

from mvsself.data import MVSDataModule
from mvsself.models import load_weights
from mvsself.systems.base import MVSModule
from mvsself.tasks.devices import trainer_settings

log = logging.getLogger(__name__)


def build_datamodule(cfg: DictConfig) -> MVSDataModule:
    return hydra.utils.instantiate(cfg.data, _convert_="all")


def build_unseen_datamodule(cfg: DictConfig, trained_at: tuple[int, int] | None) -> MVSDataModule | None:
    """The test scans of ``eval.unseen``: the configured synthetic data's generator (its rig, sizes, lights and
    loading) with photographs for textures, anti-aliased, in a folder of its own, inferred as if trained at
    ``trained_at`` (the configured data's training size: the levels at test time follow from it); ``None`` where
    ``eval.unseen`` names no scan or the data is not generated."""
    if not cfg.eval.get("unseen") or not cfg.eval.unseen.scans or "generator" not in cfg.data:
        return None
    unseen = cfg.eval.unseen
    generator = OmegaConf.to_container(cfg.data.generator, resolve=True)
    generator |= {"train_scans": [], "val_scans": [], "test_scans": list(unseen.scans)}
    generator |= {"texture_photos": list(unseen.texture_photos), "supersample": unseen.supersample}
    datamodule = hydra.utils.instantiate(cfg.data, root=unseen.root, generator=generator, _convert_="all")
    datamodule.trained_at = trained_at
    return datamodule


def build_net(cfg: DictConfig, *, ckpt: str | Path | None) -> torch.nn.Module:
    """The configured backbone, with the weights of the checkpoint file ``ckpt`` if one is given."""
    return _with_weights(hydra.utils.instantiate(cfg.model), ckpt)


def build_system(cfg: DictConfig, name: str, *, ckpt: str | Path | None, **overrides) -> MVSModule:
    """The LightningModule ``cfg.system.<name>`` (``overrides`` merge into its node), its network loaded
    from the checkpoint file ``ckpt`` if one is given."""
    module = hydra.utils.instantiate(cfg.system[name], **overrides)
    _with_weights(module.net, ckpt)
    return module


def _with_weights(net: torch.nn.Module, ckpt: str | Path | None) -> torch.nn.Module:
    if ckpt:
        load_weights(net, ckpt)
        log.info("starting from %s", ckpt)
    return net


def build_trainer(cfg: DictConfig, stage: str, extra_callbacks: Sequence = (), **overrides) -> L.Trainer:
    """The configured Trainer with its callbacks and loggers; checkpoints and logs are named by stage.

    ``overrides`` replace trainer settings for this stage (self-training counts epochs, not steps), over
    those the device needs (:func:`~mvsself.tasks.devices.trainer_settings`: determinism on CUDA).
    """
    callbacks = list(extra_callbacks)
    for name, node in (cfg.get("callbacks") or {}).items():
        callback = hydra.utils.instantiate(node)
        if name == "model_checkpoint":
            callback.filename = f"{stage}-{{epoch:02d}}-{{step}}"
            callback.CHECKPOINT_NAME_LAST = f"{stage}-last"
        callbacks.append(callback)
    loggers = [hydra.utils.instantiate(node, version=stage) for node in (cfg.get("logger") or {}).values()]
    settings = {**trainer_settings(cfg), **overrides}
    return hydra.utils.instantiate(cfg.trainer, callbacks=callbacks, logger=loggers or False, **settings)

"""A model's depth error on the held-out views (the validation split, when it has ground truth)."""

from __future__ import annotations

import lightning as L
import torch
from omegaconf import DictConfig
from torch.utils.data import DataLoader, Subset

from mvsself import dist
from mvsself.data import MVSDataModule
from mvsself.eval import evaluate_depth
from mvsself.tasks.launching import evaluation_device


def held_out_loader(datamodule: MVSDataModule):
    """The validation split's loader when it has ground truth (for metrics only), else ``None``.

    Under DDP, this rank's share of the views (``evaluate_depth`` adds up the shares).
    """
    if datamodule.depth_source["val"] != "gt" or not datamodule.scenes("val"):
        return None
    loader = datamodule.val_dataloader()
    if not dist.is_distributed():
        return loader
    mine = Subset(loader.dataset, dist.shard(range(len(loader.dataset))))
    return DataLoader(mine, batch_size=loader.batch_size, num_workers=loader.num_workers)


def evaluate_held_out(
    cfg: DictConfig, net: torch.nn.Module, datamodule: MVSDataModule, desc: str, trainer: L.Trainer | None = None
) -> dict:
    """``depth/...`` of ``net`` on the held-out views; ``{}`` without such views.

    First, with or without them, ``net`` goes to the evaluation device (the device of ``trainer``'s strategy,
    after a fit; else :func:`~mvsself.tasks.launching.evaluation_device`) with rank 0's weights and statistics
    on every rank (without synchronised batch norms each rank's differ after training).
    """
    net.to(trainer.strategy.root_device if trainer is not None else evaluation_device(cfg))
    dist.broadcast_module(net)
    loader = held_out_loader(datamodule)
    if loader is None:
        return {}
    return evaluate_depth(net, loader, cfg.depth_thresholds, progress=dist.rank() == 0, desc=desc)

"""Pieces the tasks share."""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from pathlib import Path

import hydra
import lightning as L
import torch
from omegaconf import DictConfig
from torch.utils.data import DataLoader, Subset

from mvsself import dist
from mvsself.data import MVSDataModule
from mvsself.eval import evaluate_depth
from mvsself.io import LockBusyError
from mvsself.models.checkpoint import write_weights
from mvsself.tasks.devices import trainer_settings

# how long the other processes of a multi-process launch wait for rank 0 to generate the data
DATA_WAIT_S = 4 * 3600


def build_datamodule(cfg: DictConfig) -> MVSDataModule:
    return hydra.utils.instantiate(cfg.data, _convert_="all")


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


def evaluation_device(cfg: DictConfig) -> torch.device:
    """Where the tasks' own inference runs (evaluation, ``task=eval``): this process's GPU when the
    trainer is set to GPUs and one is here, else the CPU. Lightning hands a trained network back on the CPU."""
    if str(cfg.trainer.get("accelerator") or "auto") not in ("auto", "gpu", "cuda") or not torch.cuda.is_available():
        return torch.device("cpu")
    if dist.is_distributed() and torch.distributed.get_backend() == "nccl":  # Lightning bound this rank to its GPU
        return torch.device("cuda", torch.cuda.current_device())
    local_rank = _local_rank()
    devices = cfg.trainer.get("devices")
    if isinstance(devices, str) and "," in devices:
        devices = [int(d) for d in devices.split(",") if d.strip()]
    if isinstance(devices, Sequence) and not isinstance(devices, str):  # a list of GPU indices
        return torch.device("cuda", int(devices[local_rank % len(devices)]))
    return torch.device("cuda", local_rank % torch.cuda.device_count())


def _local_rank() -> int:
    """This process's index on its node: torchrun's and Lightning's ``LOCAL_RANK``, else srun's ``SLURM_LOCALID``."""
    if "LOCAL_RANK" in os.environ:
        return int(os.environ["LOCAL_RANK"])
    if int(os.environ.get("SLURM_NTASKS", "1")) > 1:
        return int(os.environ.get("SLURM_LOCALID", "0"))
    return 0


def join_launch(cfg: DictConfig) -> torch.device:
    """For a task without a Lightning strategy (``task=eval``, ``task=pseudo``): join a torchrun launch's
    group, if any, with the trainer's collective timeout; the device to run on."""
    device = evaluation_device(cfg)
    strategy = cfg.trainer.get("strategy")
    timeout = strategy.get("timeout") if isinstance(strategy, DictConfig) else None
    dist.join_launch_group(device, hydra.utils.instantiate(timeout) if timeout else dist.COLLECTIVE_TIMEOUT)
    return device


def evaluate_held_out(
    cfg: DictConfig, net: torch.nn.Module, datamodule: MVSDataModule, desc: str, trainer: L.Trainer | None = None
) -> dict:
    """``depth/...`` of ``net`` on the held-out views; ``{}`` without such views.

    First, with or without them, ``net`` goes to the evaluation device (the device of ``trainer``'s strategy,
    after a fit; else :func:`evaluation_device`) with rank 0's weights and statistics on every rank (without
    synchronised batch norms each rank's differ after training).
    """
    net.to(trainer.strategy.root_device if trainer is not None else evaluation_device(cfg))
    dist.broadcast_module(net)
    loader = held_out_loader(datamodule)
    if loader is None:
        return {}
    return evaluate_depth(net, loader, cfg.depth_thresholds, progress=dist.rank() == 0, desc=desc)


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


def prepare_data(cfg: DictConfig, metrics: dict) -> MVSDataModule:
    """Instantiate the data and let it prepare itself (the synthetic data generates if missing).

    Under a multi-process launch (torchrun, srun) every process gets here before any process
    group exists: whichever takes the data folder's lock generates, the others wait for it.
    """
    datamodule = build_datamodule(cfg)
    deadline = time.monotonic() + DATA_WAIT_S
    while True:
        try:
            metrics.update(datamodule.prepare_data() or {})
            return datamodule
        except LockBusyError:
            if dist.launched_as_rank_zero() or time.monotonic() > deadline:
                raise
            time.sleep(2.0)


def save_weights(net: torch.nn.Module, path: Path, stage: str) -> None:
    """``{"state_dict", "stage"}`` to ``path``, atomically, by rank 0 alone (the others wait for it)."""

    dist.on_rank_zero(lambda: write_weights(path, net, stage))

"""A task's process within its launch (one process, or one of torchrun's or srun's): the data prepared once
for all of them, the device this process runs on, the process group it joins, the weights rank 0 writes."""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Sequence
from pathlib import Path

import hydra
import torch
from omegaconf import DictConfig

from mvsself import dist
from mvsself.data import MVSDataModule
from mvsself.io import LockBusyError
from mvsself.models.checkpoint import write_weights
from mvsself.tasks.building import build_datamodule

# how long the other processes of a multi-process launch wait for rank 0 to generate the data
DATA_WAIT_S = 4 * 3600

log = logging.getLogger(__name__)


def prepare_data(cfg: DictConfig, metrics: dict, datamodule: MVSDataModule | None = None) -> MVSDataModule:
    """``datamodule`` (default: the configured one, instantiated) prepared: the synthetic data generates
    if missing.

    Whichever process takes the data folder's lock generates, and every other waits for it (up to
    ``DATA_WAIT_S``) and then finds the data made: the processes of a multi-process launch (torchrun, srun),
    which all get here before any process group exists, and jobs run side by side on the same data (a
    multirun's parallel jobs, five seeds at once), which would otherwise stop at the end of their training
    when the unseen scene is generated for their evaluation.
    """
    datamodule = build_datamodule(cfg) if datamodule is None else datamodule
    deadline = time.monotonic() + DATA_WAIT_S
    waiting = False
    while True:
        try:
            metrics.update(datamodule.prepare_data() or {})
            return datamodule
        except LockBusyError as busy:
            if time.monotonic() > deadline:
                raise
            if not waiting and dist.launched_as_rank_zero():  # one line a job, not one a process
                log.info("another process (%s) is %s: waiting for it", busy.holder, busy.what)
            waiting = True
            time.sleep(2.0)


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


def save_weights(net: torch.nn.Module, path: Path, stage: str) -> None:
    """``{"state_dict", "stage"}`` to ``path``, atomically, by rank 0 alone (the others wait for it)."""

    dist.on_rank_zero(lambda: write_weights(path, net, stage))

"""What a training run may ask of its device, checked at start-up, and the Trainer settings that follow.

* ``trainer.precision``: ``32-true`` (the default), ``bf16-mixed`` or ``16-mixed`` (Lightning's autocast of the
  training step; ``16-mixed`` with its gradient scaler). Under them the convolutions run in reduced precision
  and the geometry stays float32 (:mod:`mvsself.geometry.precision`): on CPU ``bf16-mixed`` trains exactly as
  ``model.conv_autocast=bfloat16`` does (``tests/systems``). The ``-true`` half precisions (the whole network,
  its batch norms and the cameras in half precision), ``64-true`` and Transformer Engine are refused.
* ``model.conv_autocast=float16`` does not train (no gradient scaler: float16 gradients underflow), except
  under ``trainer.precision=16-mixed``; bfloat16 needs none.
* ``trainer.deterministic=true`` on CUDA: three ops of the network and the loss have no deterministic CUDA
  backward, so the Trainer gets ``deterministic="warn"`` (``torch.use_deterministic_algorithms(True,
  warn_only=True)``: every other op deterministic, these warn) and the run says it is not bit-reproducible.
  On CPU the setting is used as it is (and the default runs are bit-reproducible without it).
* ``trainer=ddp`` under ``-m`` (multirun) with Hydra's own launcher is refused: Lightning starts the other
  ranks by re-running the command line, sweep included.
"""

from __future__ import annotations

import logging

from hydra.types import RunMode
from omegaconf import DictConfig

log = logging.getLogger(__name__)

# the tasks that build a Trainer and train
TRAINING_TASKS = ("train_unsup", "train_sup", "self_train", "pipeline")

# Lightning's names (and its short aliases) of the precisions a run may train with
PRECISIONS = {"32": "32-true", "32-true": "32-true", "bf16": "bf16-mixed", "bf16-mixed": "bf16-mixed"}
PRECISIONS |= {"16": "16-mixed", "16-mixed": "16-mixed"}

# the ops of the training step without a deterministic CUDA backward
NONDETERMINISTIC_CUDA_OPS = (
    "grid_sample (the warps, geometry/warping.py)",
    "bicubic upsampling (the depth between levels, models/cvp_mvsnet.py)",
    "reflection padding (SSIM, losses/photometric.py)",
)

# Hydra launchers under which each job runs in processes its launcher made, one per GPU (so Lightning spawns none)
RANK_LAUNCHERS = ("hydra_plugins.hydra_submitit_launcher.submitit_launcher.SlurmLauncher",)


class LaunchError(ValueError):
    """A way of launching that cannot work; raised before any work, and ends a sweep rather than one job."""


def check_training_devices(cfg: DictConfig) -> None:
    """Refuse a training task's precision settings that would train wrongly (``ValueError`` naming the key)."""
    if cfg.get("task") not in TRAINING_TASKS:
        return
    trainer = cfg.get("trainer") or {}
    precision = training_precision(trainer)
    conv = (cfg.get("model") or {}).get("conv_autocast")
    float16 = conv not in (None, "auto") and getattr(_torch(), str(conv), None) is _torch().float16
    if float16 and precision != "16-mixed":
        raise ValueError(
            f"model.conv_autocast={conv} does not train: float16 gradients underflow without a gradient scaler, "
            "and none runs here. Train with model.conv_autocast=bfloat16 (or auto), or with "
            "trainer.precision=16-mixed (Lightning's autocast and gradient scaler); float16 inference "
            "(eval.autocast, pseudo.callback.labeler.inference.autocast) is fine"
        )


def training_precision(trainer: DictConfig | dict) -> str:
    """``trainer.precision`` as Lightning's full name (``32-true`` when unset); a ``ValueError`` for one refused."""
    value = trainer.get("precision")
    name = "32-true" if value is None else str(value)
    if name in PRECISIONS:
        return PRECISIONS[name]
    raise ValueError(
        f"trainer.precision={name} is not supported: use 32-true (the default), bf16-mixed or 16-mixed "
        "(Lightning's autocast: reduced-precision convolutions, float32 geometry and loss), or "
        "model.conv_autocast=bfloat16 (bf16 convolutions only). The -true half precisions would run the "
        "batch norms, the cameras and the warps' sampling grids in half precision (pixels off at DTU's size); "
        "64-true and Transformer Engine are untested"
    )


def check_launch(cfg: DictConfig, hydra_cfg: DictConfig | None) -> None:
    """Refuse ``trainer=ddp`` in a Hydra multirun whose launcher runs jobs in this process (:class:`LaunchError`).

    Lightning's DDP strategy starts ranks 1..N-1 by re-running ``sys.argv``: under ``-m`` each would start the
    whole sweep again. ``hydra_cfg``: ``HydraConfig.get()`` (``None`` outside Hydra: nothing to check).
    """
    if hydra_cfg is None or hydra_cfg.get("mode") != RunMode.MULTIRUN or not is_ddp(cfg.get("trainer")):
        return
    launcher = str((hydra_cfg.get("launcher") or {}).get("_target_", ""))
    if launcher in RANK_LAUNCHERS:
        return
    raise LaunchError(
        "trainer=ddp cannot run under -m (multirun) with this launcher: Lightning starts the other GPUs' "
        "processes by re-running this command line, and each would run the whole sweep again. Run each job "
        "alone, without -m (Lightning starts one process per visible GPU); or launch each job under torchrun or "
        "srun, one process per GPU (the commands are in conf/trainer/ddp.yaml); or sweep on a SLURM cluster "
        "with -m hydra/launcher=slurm (one SLURM job per sweep job, one task per GPU)"
    )


def is_ddp(trainer: DictConfig | dict | None) -> bool:
    """Whether the trainer config asks for Lightning's DDP: a ``DDPStrategy`` node, a ``ddp*`` name, or the
    ``auto`` strategy on several devices (which Lightning makes DDP)."""
    trainer = trainer or {}
    strategy = trainer.get("strategy") or "auto"
    if not isinstance(strategy, str):
        return "DDPStrategy" in str(strategy.get("_target_", ""))
    if strategy != "auto":
        return strategy.startswith("ddp")
    devices, nodes = trainer.get("devices", "auto"), int(trainer.get("num_nodes") or 1)
    if isinstance(devices, str) and devices not in ("auto", "-1"):
        devices = [d for d in devices.split(",") if d.strip()] if "," in devices else int(devices)
    if devices in ("auto", "-1", -1):  # every visible GPU
        devices = _torch().cuda.device_count() if trains_on_cuda(trainer) else 1
    count = devices if isinstance(devices, int) else len(devices)
    return count * nodes > 1


def trains_on_cuda(trainer: DictConfig | dict) -> bool:
    """Whether Lightning will put this trainer on CUDA GPUs (``gpu`` / ``cuda``, or ``auto`` with one here)."""
    accelerator = str(trainer.get("accelerator") or "auto")
    return accelerator in ("gpu", "cuda") or (accelerator == "auto" and _torch().cuda.is_available())


def _torch():
    """torch, imported by the few checks that ask it and not with this module: the command line checks a
    launch (:func:`check_launch`) before any task, and without it."""
    import torch

    return torch


def trainer_settings(cfg: DictConfig) -> dict:
    """Trainer arguments that replace the config's for this device: ``deterministic="warn"`` (and no cuDNN
    benchmarking) when determinism is asked of a CUDA run, with a warning that says so; else none."""
    trainer = cfg.trainer
    if trainer.get("deterministic") is not True or not trains_on_cuda(trainer):
        return {}
    log.warning(
        "trainer.deterministic=true: this run is not bit-reproducible on GPU. %s have no deterministic CUDA "
        "backward, so it trains with deterministic='warn' (torch.use_deterministic_algorithms(True, "
        "warn_only=True): every other op deterministic, cuDNN without benchmarking; PyTorch warns at these). "
        "Bit-reproducible runs: on CPU",
        "; ".join(NONDETERMINISTIC_CUDA_OPS),
    )
    return {"deterministic": "warn", "benchmark": False}

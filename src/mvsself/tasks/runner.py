"""Dispatch a task by name inside its run folder, and always leave ``metrics.json`` behind."""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Callable
from pathlib import Path

import lightning as L
from omegaconf import DictConfig, OmegaConf, open_dict

from mvsself import dist
from mvsself.callbacks.pseudo_label import WEIGHTS
from mvsself.io import atomic_write, exclusive_lock
from mvsself.losses.pseudo import KINDS as PSEUDO_LOSSES
from mvsself.tasks.control import control
from mvsself.tasks.devices import check_training_devices
from mvsself.tasks.evaluate import evaluate
from mvsself.tasks.generate import generate
from mvsself.tasks.pipeline import pipeline
from mvsself.tasks.self_train import pseudo, self_train, train_sup
from mvsself.tasks.summary import summary
from mvsself.tasks.train import train_unsup

log = logging.getLogger(__name__)

Task = Callable[[DictConfig, Path, dict], None]

TASKS: dict[str, Task] = {
    "generate": generate,
    "train_unsup": train_unsup,
    "train_sup": train_sup,
    "self_train": self_train,
    "pseudo": pseudo,
    "eval": evaluate,
    "summary": summary,
    "pipeline": pipeline,
    "control": control,
}


def write_metrics(run_dir: Path, metrics: dict) -> Path:
    """``metrics.json``: one flat object of final values (non-finite numbers become null)."""
    clean = {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in sorted(metrics.items())}
    path = run_dir / "metrics.json"
    with atomic_write(path, "w") as f:
        json.dump(clean, f, indent=2)
    return path


def run_task(cfg: DictConfig, run_dir: str | Path | None = None) -> dict:
    """Run ``cfg.task`` in ``run_dir`` (default: Hydra's output folder) and return its metrics.

    Tasks add their final values to a shared ``metrics`` dict as they go, so a task that
    fails part-way still leaves what it measured (and the composed config) in its folder.
    """
    check_config(cfg)
    if run_dir is None:
        run_dir = Path(cfg.paths.output_dir)
    else:  # called from code (tests, notebooks): the folder replaces Hydra's
        run_dir = Path(run_dir)
        with open_dict(cfg):
            cfg.paths.output_dir = str(run_dir)
    finished = False
    try:
        if dist.launched_as_rank_zero():
            with exclusive_lock(run_dir / ".mvsself.lock", f"writing to {run_dir}"):
                metrics = _run_locked(cfg, run_dir)
        else:
            # another rank of a multi-process run: rank 0 holds the folder's lock and writes config and metrics
            # (the tasks write checkpoints, pseudo labels and reports from rank 0; each rank evaluates its share)
            L.seed_everything(cfg.seed, workers=True, verbose=False)
            metrics = {}
            TASKS[cfg.task](cfg, run_dir, metrics)
        finished = True
        return metrics
    finally:
        dist.close_process_group(all_ranks_here=finished)


def check_config(cfg: DictConfig) -> None:
    """The choices a task reads late (self-training starts after the initialisation), checked before any work."""
    if cfg.task not in TASKS:
        raise ValueError(f"unknown task {cfg.task!r}; expected one of {sorted(TASKS)}")
    pseudo = cfg.get("pseudo") or {}
    for key, allowed in (("weights", WEIGHTS), ("loss", PSEUDO_LOSSES)):
        if key in pseudo and pseudo[key] not in allowed:
            raise ValueError(f"pseudo.{key} must be one of {allowed}, got {pseudo[key]!r}")
    check_training_devices(cfg)  # trainer.precision, model.conv_autocast


def objective(cfg: DictConfig, metrics: dict) -> float | None:
    """The value an optimising sweeper (``sweep=optuna``) minimises or maximises: the metric named by
    ``optimized_metric`` (null: none). A job without a finite one (it failed, or the name is another task's)
    returns None, which the Optuna sweeper records as a failed trial and goes on."""
    name = cfg.get("optimized_metric")
    if not name:
        return None
    value = metrics.get(name)
    if not isinstance(value, int | float) or not math.isfinite(value):
        log.warning("optimized_metric %r is %r in this job's metrics; the trial counts as failed", name, value)
        return None
    return float(value)


def _run_locked(cfg: DictConfig, run_dir: Path) -> dict:
    with atomic_write(run_dir / "config.yaml", "w") as f:
        f.write(OmegaConf.to_yaml(cfg, resolve=True))
    L.seed_everything(cfg.seed, workers=True, verbose=False)
    metrics: dict = {}
    start = time.perf_counter()
    try:
        TASKS[cfg.task](cfg, run_dir, metrics)
    except BaseException as error:
        metrics["error"] = f"{type(error).__name__}: {error}"
        raise
    finally:
        metrics[f"time/{cfg.task}_s"] = time.perf_counter() - start
        path = write_metrics(run_dir, metrics)
        log.info("metrics written to %s", path)
    return metrics

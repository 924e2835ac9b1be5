"""Entry point: ``python run.py task=<name> [overrides]`` (see conf/config.yaml)."""

import os
from pathlib import Path

os.environ.setdefault("MVSSELF_ROOT", str(Path(__file__).resolve().parent))

import logging

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig

from mvsself.tasks import run_task
from mvsself.tasks.runner import objective


@hydra.main(version_base="1.3", config_path="conf", config_name="config")
def main(cfg: DictConfig) -> float | None:
    try:
        metrics = run_task(cfg)
    except Exception:
        if HydraConfig.get().mode != RunMode.MULTIRUN:
            raise
        # one bad job must not end a sweep: its metrics.json says why, task=summary shows it
        logging.getLogger("mvsself").exception("job %s failed", HydraConfig.get().job.num)
        metrics = {}
    return objective(cfg, metrics)  # what an optimising sweeper (optuna) reads


if __name__ == "__main__":
    main()

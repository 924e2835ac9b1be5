"""Entry point: ``python run.py task=<name> [overrides]`` (see conf/config.yaml)."""

import os
from pathlib import Path

os.environ.setdefault("MVSSELF_ROOT", str(Path(__file__).resolve().parent))

import hydra
from omegaconf import DictConfig

from mvsself.tasks import run_task


@hydra.main(version_base="1.3", config_path="conf", config_name="config")
def main(cfg: DictConfig) -> None:
    run_task(cfg)


if __name__ == "__main__":
    main()

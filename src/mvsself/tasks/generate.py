"""task=generate: write the built-in synthetic dataset to ``data.root``."""

from __future__ import annotations

from pathlib import Path

from omegaconf import DictConfig

from mvsself.data import SyntheticDataModule
from mvsself.tasks.building import build_datamodule


def generate(cfg: DictConfig, run_dir: Path, metrics: dict) -> None:
    datamodule = build_datamodule(cfg)
    if not isinstance(datamodule, SyntheticDataModule):
        raise ValueError(f"task=generate writes the synthetic data: use data=synthetic (got {cfg.data._target_})")
    metrics.update(datamodule.prepare_data())
    metrics["data/root"] = str(datamodule.root)

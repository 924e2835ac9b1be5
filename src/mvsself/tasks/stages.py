"""Pieces the tasks share."""

from __future__ import annotations

from pathlib import Path

import hydra
from omegaconf import DictConfig

from mvsself.data import MVSDataModule


class StageNotImplementedError(NotImplementedError):
    """A stage that a later issue builds; raised instead of producing anything fake."""


def not_implemented(task: str, what: str, issue: int):
    def run(cfg: DictConfig, run_dir: Path, metrics: dict) -> None:
        raise StageNotImplementedError(f"task={task}: {what} is not implemented yet (issue {issue})")

    run.__name__ = task
    return run


def build_datamodule(cfg: DictConfig) -> MVSDataModule:
    return hydra.utils.instantiate(cfg.data, _convert_="all")


def prepare_data(cfg: DictConfig, metrics: dict) -> MVSDataModule:
    """Instantiate the data and let it prepare itself (the synthetic data generates if missing)."""
    datamodule = build_datamodule(cfg)
    metrics.update(datamodule.prepare_data() or {})
    return datamodule

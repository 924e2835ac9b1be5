"""task=pipeline (the default): the whole self-supervised method, end to end.

data (generated if missing) -> unsupervised initialisation -> T rounds of pseudo labels and
self-training -> evaluation. Stages that are not built yet stop the run with a clear error.
"""

from __future__ import annotations

from pathlib import Path

from omegaconf import DictConfig

from mvsself.tasks.stages import StageNotImplementedError, prepare_data


def pipeline(cfg: DictConfig, run_dir: Path, metrics: dict) -> None:
    prepare_data(cfg, metrics)
    raise StageNotImplementedError(
        "task=pipeline: the data is ready; the next stage, unsupervised initialisation, "
        "is not implemented yet (issue 4)"
    )

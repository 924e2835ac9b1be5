"""task=pipeline (the default): the whole self-supervised method, end to end.

data (generated if missing) -> unsupervised initialisation -> T rounds of pseudo labels and
self-training -> evaluation. Each stage's metrics are prefixed by the stage (``init/...``);
stages that are not built yet stop the run with a clear error once the earlier ones are done.
"""

from __future__ import annotations

import time
from pathlib import Path

from omegaconf import DictConfig

from mvsself.tasks.stages import StageNotImplementedError
from mvsself.tasks.train import train_unsup


def pipeline(cfg: DictConfig, run_dir: Path, metrics: dict) -> None:
    init: dict = {}
    start = time.perf_counter()
    try:
        train_unsup(cfg, run_dir, init)
    finally:
        metrics.update({k if k.startswith(("data/", "time/")) else f"init/{k}": v for k, v in init.items()})
        metrics["time/init_s"] = time.perf_counter() - start
    raise StageNotImplementedError(
        "task=pipeline: the unsupervised initialisation is done (see init/... in metrics.json and "
        f"{run_dir / 'checkpoints'}); the next stage, pseudo labels and self-training, is not implemented yet (issue 5)"
    )

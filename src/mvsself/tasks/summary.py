"""task=summary: one table (markdown, CSV, heat map for two parameters) from a multirun folder."""

from __future__ import annotations

import logging
from pathlib import Path

from omegaconf import DictConfig

from mvsself.eval.summary import read_jobs, write_summary

log = logging.getLogger(__name__)


def summary(cfg: DictConfig, run_dir: Path, metrics: dict) -> None:
    if not cfg.summary.dir:
        raise ValueError("task=summary reads a multirun folder: give summary.dir=outputs/multirun/<task>/<time>")
    jobs = read_jobs(cfg.summary.dir)  # the folder and its jobs checked before anything is written
    written = write_summary(cfg.summary.dir, list(cfg.summary.metrics), cfg.summary.heatmap)
    metrics.update({"summary/jobs": len(jobs), "summary/failed": sum(j.status != "ok" for j in jobs)})
    log.info("summary of %d jobs: %s\n%s", len(jobs), written["md"], written["md"].read_text())

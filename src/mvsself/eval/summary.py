"""One table from a multirun: every job's swept parameters, status and chosen metrics.

A job folder is a numbered folder of the sweep with ``.hydra/overrides.yaml`` and
``metrics.json``; a failed job's ``metrics.json`` has an ``error`` entry, a killed one has none
at all, and both become rows that say so instead of stopping the summary.
"""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from omegaconf import OmegaConf

from mvsself.eval.figures import heatmap_figure, save_figure
from mvsself.io import atomic_write


@dataclass
class Job:
    name: str
    overrides: dict[str, str]
    metrics: dict = field(default_factory=dict)
    status: str = "ok"


def read_jobs(sweep_dir: str | Path) -> list[Job]:
    sweep_dir = Path(sweep_dir)
    if not sweep_dir.is_dir():
        raise FileNotFoundError(f"{sweep_dir}: no such multirun folder")
    folders = sorted((p for p in sweep_dir.iterdir() if p.is_dir() and p.name.isdigit()), key=lambda p: int(p.name))
    if not folders:
        raise FileNotFoundError(f"{sweep_dir}: no job folders (0/, 1/, ...) in it; is it a multirun folder?")
    jobs = []
    for folder in folders:
        overrides_file = folder / ".hydra" / "overrides.yaml"
        items = list(OmegaConf.load(overrides_file)) if overrides_file.is_file() else []
        overrides = dict(item.split("=", 1) for item in items or [] if "=" in item)
        job = Job(folder.name, overrides)
        metrics_file = folder / "metrics.json"
        if not metrics_file.is_file():
            job.status = "no metrics.json (killed or still running)"
        else:
            try:
                job.metrics = json.loads(metrics_file.read_text())
            except json.JSONDecodeError as error:
                job.status = f"unreadable metrics.json: {error}"
            if "error" in job.metrics:
                job.status = "failed: " + " ".join(str(job.metrics["error"]).split())
        jobs.append(job)
    return jobs


def swept_parameters(jobs: list[Job]) -> list[str]:
    """The overrides whose values differ between jobs, in command-line order."""
    keys = list(dict.fromkeys(k for job in jobs for k in job.overrides))
    return [k for k in keys if len({job.overrides.get(k) for job in jobs}) > 1]


def metric_columns(jobs: list[Job], suffixes: list[str]) -> list[str]:
    keys = sorted({k for job in jobs for k, v in job.metrics.items() if isinstance(v, (int, float))})
    return [k for k in keys if any(k.endswith(s) for s in suffixes)]


def _cell(value) -> str:
    if isinstance(value, float):
        return "–" if not math.isfinite(value) else f"{value:.4g}"
    return "–" if value is None else " ".join(str(value).split()).replace("|", "/")  # one table line


def write_summary(sweep_dir: str | Path, suffixes: list[str], heatmap_metric: str | None = None) -> dict[str, Path]:
    """``summary.md``, ``summary.csv`` and, for a two-parameter sweep, ``summary_heatmap.png`` in ``sweep_dir``."""
    sweep_dir = Path(sweep_dir)
    jobs = read_jobs(sweep_dir)
    params, columns = swept_parameters(jobs), metric_columns(jobs, suffixes)
    header = ["job", *params, "status", *columns]
    rows = [
        [job.name, *(job.overrides.get(p, "") for p in params), job.status, *(job.metrics.get(c) for c in columns)]
        for job in jobs
    ]
    buffer = io.StringIO()
    csv.writer(buffer).writerows([header, *rows])
    written = {"csv": sweep_dir / "summary.csv", "md": sweep_dir / "summary.md"}
    with atomic_write(written["csv"], "w") as f:
        f.write(buffer.getvalue())
    lines = [f"# Sweep {sweep_dir}", "", f"{len(jobs)} jobs, {sum(j.status == 'ok' for j in jobs)} finished.", ""]
    lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(_cell(v) for v in row) + " |" for row in rows]
    varying = [c for c in columns if len({_cell(job.metrics.get(c)) for job in jobs}) > 1]  # as shown
    metric = heatmap_metric or next(iter(varying or columns), None)
    if len(params) == 2 and metric is not None:
        written["heatmap"] = sweep_dir / "summary_heatmap.png"
        save_figure(heatmap(jobs, params, metric), written["heatmap"])
        lines += ["", f"![{metric}](summary_heatmap.png)"]
    with atomic_write(written["md"], "w") as f:
        f.write("\n".join(lines) + "\n")
    return written


def heatmap(jobs: list[Job], params: list[str], metric: str) -> Figure:
    """Rows: values of ``params[0]``, columns: ``params[1]``; each cell shows ``metric`` (grey: no value)."""

    def ordered(values):
        try:
            return sorted(values, key=float)
        except ValueError:
            return sorted(values)

    ys = ordered({j.overrides[params[0]] for j in jobs})
    xs = ordered({j.overrides[params[1]] for j in jobs})
    grid = np.full((len(ys), len(xs)), np.nan)
    for job in jobs:
        value = job.metrics.get(metric)
        if isinstance(value, (int, float)) and job.status == "ok":
            grid[ys.index(job.overrides[params[0]]), xs.index(job.overrides[params[1]])] = value
    return heatmap_figure(grid, ys, xs, params[0], params[1], metric)

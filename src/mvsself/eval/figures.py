"""Figures of a run and of a sweep (matplotlib, drawn off-screen, written atomically as PNG).

Each metric gets a panel of its own with its own axis: a cloud's 1.7 mm and a depth error's 8 mm do not
share a scale. The figures are built on ``matplotlib.figure.Figure`` directly (no pyplot state), so they
draw in worker processes and threads alike.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import matplotlib
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from mvsself.io import atomic_write


def save_figure(figure: Figure, path: str | Path, dpi: int = 110) -> Path:
    FigureCanvasAgg(figure)
    with atomic_write(path) as f:
        figure.savefig(f, format="png", dpi=dpi, bbox_inches="tight")
    return Path(path)


def _finite(value) -> bool:
    return isinstance(value, int | float) and math.isfinite(value)


def _point_labels(values: np.ndarray) -> list[str]:
    """Each value with three significant digits, or, where that writes two different values alike (99.965 and
    99.985 both "100"), with the decimals that the panel's two closest values need."""
    labels = [f"{v:.3g}" for v in values]
    distinct = np.unique(values[np.isfinite(values)])
    if len({f"{v:.3g}" for v in distinct}) == len(distinct):
        return labels
    decimals = min(max(int(np.ceil(-np.log10(np.diff(distinct).min()))), 0), 6)
    return [f"{v:.{decimals}f}" for v in values]


def stage_figure(series: dict[str, Sequence[float | None]], stages: Sequence[str], title: str) -> Figure:
    """One panel per series (a metric over the stages ``init, iter1, ...``), each with its own y axis and its
    values written at the points; a missing value (None, NaN) leaves a gap."""
    shown = {name: values for name, values in series.items() if any(_finite(v) for v in values)}
    figure = Figure(figsize=(3.2 * max(len(shown), 1), 2.8), layout="constrained")
    figure.suptitle(title)
    x = np.arange(len(stages))
    for n, (name, values) in enumerate(shown.items()):
        axes = figure.add_subplot(1, len(shown), n + 1)
        y = np.array([v if _finite(v) else np.nan for v in values], float)
        axes.plot(x, y, marker="o", color=f"C{n}")
        for xi, yi, label in zip(x, y, _point_labels(y), strict=True):
            if np.isfinite(yi):
                axes.annotate(label, (xi, yi), textcoords="offset points", xytext=(0, 6), ha="center", fontsize=8)
        axes.set_title(name, fontsize=10)
        axes.set_xticks(x, list(stages))
        axes.margins(x=0.15, y=0.25)
        axes.grid(alpha=0.3)
    return figure


def heatmap_figure(
    grid: np.ndarray, rows: Sequence, columns: Sequence, row_name: str, column_name: str, metric: str
) -> Figure:
    """``grid[i, j]``: ``metric`` at ``row_name = rows[i]``, ``column_name = columns[j]``; each cell shows its
    value, a NaN cell (failed or missing job) is grey and says so."""
    grid = np.asarray(grid, float)
    figure = Figure(figsize=(1.2 * len(columns) + 2.5, 0.8 * len(rows) + 1.8), layout="constrained")
    axes = figure.add_subplot()
    masked = np.ma.masked_invalid(grid)
    cmap = matplotlib.colormaps["viridis"].with_extremes(bad="0.8")
    image = axes.imshow(masked, cmap=cmap, aspect="auto")
    finite = grid[np.isfinite(grid)]
    middle = (finite.min() + finite.max()) / 2 if len(finite) else 0.0
    for (i, j), value in np.ndenumerate(grid):
        if np.isfinite(value):
            ink = "black" if value > middle else "white"
            axes.text(j, i, f"{value:.3g}", ha="center", va="center", color=ink, fontsize=9)
        else:
            axes.text(j, i, "failed", ha="center", va="center", color="black", fontsize=8)
    axes.set_xticks(range(len(columns)), [str(c) for c in columns])
    axes.set_yticks(range(len(rows)), [str(r) for r in rows])
    axes.set_xlabel(column_name)
    axes.set_ylabel(row_name)
    axes.set_title(metric)
    if len(finite):
        figure.colorbar(image, ax=axes, shrink=0.9)
    return figure


def picture_grid(rows: dict[str, Sequence[tuple[str, np.ndarray]]], title: str = "") -> Figure:
    """Pictures (RGB in [0, 1]) in a grid, one row per key (a stage, say), each picture titled; a row with
    fewer pictures leaves its last cells empty."""
    n_columns = max((len(r) for r in rows.values()), default=1)
    first = next((p for r in rows.values() for _, p in r), np.zeros((1, 1, 3)))
    aspect = first.shape[1] / first.shape[0]
    cell_height = 2.2
    figure = Figure(figsize=(cell_height * aspect * n_columns, cell_height * len(rows) + 0.4), layout="constrained")
    if title:
        figure.suptitle(title)
    grid = figure.subplots(len(rows), n_columns, squeeze=False)
    for (name, pictures), axes_row in zip(rows.items(), grid, strict=True):
        for column, axes in enumerate(axes_row):
            axes.set_axis_off()
            if column < len(pictures):
                label, picture = pictures[column]
                axes.imshow(np.clip(picture, 0, 1))
                axes.set_title(f"{name}: {label}", fontsize=9)
    return figure

"""``report.md``: the pipeline's metrics as tables a reader can take in at a glance."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

from mvsself.eval.depth_metrics import threshold_name
from mvsself.eval.pictures import curves_picture
from mvsself.io import atomic_write, write_image


def _fmt(value, percent: bool = False) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "–"
    return f"{100 * value:.1f} %" if percent else f"{value:.3f}"


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    return lines + ["| " + " | ".join(row) + " |" for row in rows]


def _stage_curves(metrics: dict, stages: Sequence[str]):
    names = {"held-out depth abs err": "depth/abs_err", "test depth abs err": "test/depth/abs_err"}
    names |= {"cloud overall": "pcd/overall"}
    series = {label: [metrics.get(f"{s}/{key}") for s in stages] for label, key in names.items()}
    return curves_picture(series, list(stages), "errors per stage (scene units; lower is better)")


def write_pipeline_report(
    run_dir: Path, metrics: dict, stages: Sequence[str], rounds: int, thresholds: Sequence[float]
) -> Path:
    within = [threshold_name(t) for t in thresholds]
    fscores = sorted({k.split("/", 2)[2] for k in metrics if k.count("/") == 2 and "/pcd/fscore_" in k})
    lines = [f"# Self-supervised CVP-MVSNet: {run_dir.name}", ""]
    lines += [
        "## Models per stage",
        "",
        "Held-out views (depth, scene units) and test scans (fused cloud, DTU protocol).",
        "",
    ]
    header = ["stage", "depth abs err", *(f"within {t:g}" for t in thresholds), "test depth abs err"]
    header += ["acc", "comp", "overall", *(f"f-score@{f.split('_', 1)[1]}" for f in fscores or ["fscore_"])]
    rows = []
    for stage in stages:
        m = {k[len(stage) + 1 :]: v for k, v in metrics.items() if k.startswith(f"{stage}/")}
        row = [stage, _fmt(m.get("depth/abs_err")), *(_fmt(m.get(f"depth/{w}"), True) for w in within)]
        row += [_fmt(m.get("test/depth/abs_err"))]
        row += [_fmt(m.get(f"pcd/{k}")) for k in ("acc", "comp", "overall")]
        row += [_fmt(m.get(f"pcd/{f}" if fscores else "pcd/fscore"), True) for f in fscores or ["fscore"]]
        rows.append(row)
    lines += _table(header, rows)
    lines += [
        "",
        "## Pseudo labels per round",
        "",
        "Coverage of the training views and error against ground truth (never used for training).",
        "",
    ]
    header = [
        "round",
        "kept by filter",
        "fused points",
        "coverage",
        "label abs err",
        *(f"within {t:g}" for t in thresholds),
    ]
    rows = []
    for k in range(1, rounds + 1):
        m = {key[len(f"pseudo/iter{k}/") :]: v for key, v in metrics.items() if key.startswith(f"pseudo/iter{k}/")}
        points = m.get("points")
        rows.append(
            [
                str(k),
                _fmt(m.get("kept_fraction"), True),
                f"{int(points):,}" if points is not None else "–",
                _fmt(m.get("coverage"), True),
                _fmt(m.get("abs_err")),
                *(_fmt(m.get(w), True) for w in within),
            ]
        )
    lines += _table(header, rows)
    if len(stages) > 1:
        lines += ["", "![metrics per stage](report_stages.png)"]
        write_image(run_dir / "report_stages.png", _stage_curves(metrics, stages))
    timings = sorted((k, v) for k, v in metrics.items() if "time/" in k and isinstance(v, (int, float)))
    lines += ["", "## Time", ""]
    lines += _table(["stage", "seconds"], [[k.replace("time/", "").removesuffix("_s"), f"{v:.1f}"] for k, v in timings])
    path = run_dir / "report.md"
    with atomic_write(path, "w") as f:
        f.write("\n".join(lines) + "\n")
    return path

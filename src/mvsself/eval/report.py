"""``report.md``: the pipeline's metrics as tables a reader can take in at a glance."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

from mvsself.eval.depth_metrics import threshold_name
from mvsself.eval.figures import picture_grid, save_figure, stage_figure
from mvsself.eval.regions import REGIONS
from mvsself.io import atomic_write, read_image


def _fmt(value, percent: bool = False) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "–"
    return f"{100 * value:.1f} %" if percent else f"{value:.3f}"


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    """A markdown table without the columns (after the first) that have no value in any row."""
    keep = [0] + [c for c in range(1, len(header)) if any(row[c] != "–" for row in rows)]
    header, rows = [header[c] for c in keep], [[row[c] for c in keep] for row in rows]
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    return lines + ["| " + " | ".join(row) + " |" for row in rows]


def _stage_figure(metrics: dict, stages: Sequence[str]):
    """Errors against ground truth per stage, a panel each; without ground truth, the GT-free shares in %."""
    names = {"held-out depth abs err": "depth/abs_err", "test depth abs err": "test/depth/abs_err"}
    names |= {"cloud overall": "pcd/overall"}
    title = "errors per stage (scene units; lower is better)"
    if not any(f"{s}/{key}" in metrics for s in stages for key in names.values()):
        names = {label: f"gt_free/{key}" for key, (label, percent) in GT_FREE.items() if percent}
        title = "without ground truth, per stage (%; higher is better)"
    series = {label: [metrics.get(f"{s}/{key}") for s in stages] for label, key in names.items()}
    if title.startswith("without"):
        series = {k: [None if v is None else 100 * v for v in values] for k, values in series.items()}
    return stage_figure(series, list(stages), title)


GT_FREE = {
    "consistent": ("consistent pixels", True),
    "consistent_in_mask": ("consistent in mask", True),
    "photo_err": ("photometric err", False),
    "photo_err_in_mask": ("photometric err in mask", False),
    "mask_inside": ("points inside masks", True),
    "object_inside": ("object points inside other masks", True),
    "mask_covered": ("mask covered", True),
}


def _gt_free_table(metrics: dict, stages: Sequence[str]) -> list[str]:
    present = [k for k in GT_FREE if any(f"{s}/gt_free/{k}" in metrics for s in stages)]
    if not present:
        return []
    lines = [
        "",
        "## Without ground truth",
        "",
        "Test scans: pixels whose depth more than n_min neighbour views agree with, photometric",
        "re-projection error (mean |RGB| difference in [0, 1], best source), and the fused cloud",
        "against the object masks (see `eval/gt_free.py`). Higher is better except the errors.",
        "",
    ]
    rows = [[s, *(_fmt(metrics.get(f"{s}/gt_free/{k}"), GT_FREE[k][1]) for k in present)] for s in stages]
    return lines + _table(["stage", *(GT_FREE[k][0] for k in present)], rows)


# What self-training must do to count as helping (issue #33): against the initialisation, the held-out depth
# error at most 0.80 of it, the test cloud's overall distance at most 0.95 of it, the f-score at the first
# threshold at least its.
HEADLINE_CRITERIA = {"depth/abs_err": 0.80, "pcd/overall": 0.95}


def _headline(metrics: dict, stages: Sequence[str]) -> list[str]:
    """One line per self-training stage: its held-out depth, cloud and f-score against the first stage's, and
    whether each passes :data:`HEADLINE_CRITERIA`; nothing where the first stage has no such score."""
    first, lines = stages[0] if stages else None, []
    for stage in stages[1:]:
        parts = []
        for key, label in (("depth/abs_err", "held-out depth"), ("pcd/overall", "cloud overall")):
            start, now = metrics.get(f"{first}/{key}"), metrics.get(f"{stage}/{key}")
            if _finite(start) and _finite(now) and start > 0:
                ratio, limit = now / start, HEADLINE_CRITERIA[key]
                parts.append(f"{label} x{ratio:.2f} ({'passes' if ratio <= limit else 'fails'} <= {limit:.2f})")
        start, now = metrics.get(f"{first}/pcd/fscore"), metrics.get(f"{stage}/pcd/fscore")
        if _finite(start) and _finite(now):
            verdict = "passes" if now >= start else "fails"
            parts.append(f"f-score {100 * start:.1f} -> {100 * now:.1f} % ({verdict} >= {first})")
        if parts:
            lines.append(f"- **{stage} against {first}**: " + "; ".join(parts))
    return ["", *lines] if lines else []


def _finite(value) -> bool:
    return isinstance(value, int | float) and math.isfinite(value)


def _regions_table(metrics: dict, stages: Sequence[str], prefix: str = "") -> list[str]:
    """Per stage, the test views' depth error and median bias in each region of ``eval/regions.py``."""

    def value(stage: str, region: str, what: str):
        return metrics.get(f"{stage}/{prefix}test/regions/{region}/{what}")

    present = [r for r in REGIONS if any(value(s, r, "abs_err") is not None for s in stages)]
    if not present:
        return []
    rows = [[s, *(_fmt(value(s, r, w)) for r in present for w in ("abs_err", "median_bias"))] for s in stages]
    shares = ", ".join(f"{r} {_fmt(value(stages[0], r, 'share'), True)}" for r in present)
    header = ["stage", *(f"{r} {w}" for r in present for w in ("abs err", "bias"))]
    intro = (
        "The test views' depth by region (`eval/regions.py`): inside and outside the object masks, within "
        "2 pixels of a depth edge of the truth or not, and the objects' pixels among those edges (silhouettes); "
        f"bias is the median of depth - truth. Shares: {shares}."
    )
    return ["", intro, "", *_table(header, rows)]


def _unseen_table(metrics: dict, stages: Sequence[str]) -> list[str]:
    """The scene that no training scan resembles (``eval.unseen``): depth, median bias and cloud per stage."""
    keys = {"depth abs err": "test/depth/abs_err", "median bias": "test/depth/median_bias"}
    keys |= {"within 2": "test/depth/within_2", "acc": "pcd/acc", "comp": "pcd/comp", "overall": "pcd/overall"}
    keys |= {"f-score": "pcd/fscore"}
    if not any(f"{s}/unseen/{k}" in metrics for s in stages for k in keys.values()):
        return []
    rows = [
        [s, *(_fmt(metrics.get(f"{s}/unseen/{k}"), percent=k.endswith(("within_2", "fscore"))) for k in keys.values())]
        for s in stages
    ]
    intro = (
        "A scene that no training scan resembles (`eval.unseen`): the generator's geometry with photographs "
        "as textures, rendered anti-aliased. Its test views' depth (bias: median of depth - truth) and fused cloud."
    )
    lines = ["", "## Unseen scene", "", intro, "", *_table(["stage", *keys], rows)]
    return lines + _regions_table(metrics, stages, "unseen/")


def _pseudo_table(metrics: dict, rounds: int, thresholds: Sequence[float]) -> list[str]:
    """One row per pseudo-label round; nothing for a run that made no round (``task=eval``)."""
    rows = []
    shifted = any(f"pseudo/iter{k}/shift_mean" in metrics for k in range(1, rounds + 1))  # pseudo/shift=photometric
    for k in range(1, rounds + 1):
        m = {key[len(f"pseudo/iter{k}/") :]: v for key, v in metrics.items() if key.startswith(f"pseudo/iter{k}/")}
        points = m.get("points")
        row = [str(k), _fmt(m.get("kept_fraction"), True), f"{int(points):,}" if points is not None else "–"]
        row += [_fmt(m.get("coverage"), True), _fmt(m.get("abs_err")), _fmt(m.get("model_abs_err"))]
        row += [_fmt(m.get("median_bias")), _fmt(m.get("model_median_bias"))]
        row += [_fmt(m.get("edges/median_bias")), _fmt(m.get("interior/median_bias"))]
        row += [_fmt(m.get("shift_mean"))] if shifted else []
        row += [_fmt(m.get(threshold_name(t)), True) for t in thresholds]
        row += [_fmt(m.get(f"model_{threshold_name(t)}"), True) for t in thresholds[:1]]
        rows.append(row)
    if not any(cell != "–" for row in rows for cell in row[1:]):
        return []
    header = ["round", "kept by filter", "fused points", "coverage", "label abs err", "model abs err"]
    header += ["label bias", "model bias", "label bias at edges", "inside"] + (["labels' shift"] if shifted else [])
    header += [f"within {t:g}" for t in thresholds] + [f"model within {t:g}" for t in thresholds[:1]]
    intro = (
        "Coverage of the training views and error against ground truth (never used for training); the model "
        "columns are the depths the round's labels were made from, on the same labelled pixels at the label "
        "size (block means of the high-resolution depths): self-training can only help where the labels beat "
        "them. Bias: the median of depth - truth (below 0, nearer the camera); a bias the labels share with the "
        "model passes every consistency test; at edges: within 2 pixels of a depth edge of the truth, inside: "
        "the rest; the labels' shift (`pseudo/shift=photometric`) is what was added to "
        "every label of a scan to take such a bias out, chosen by the photographs (mean over the scans)."
    )
    return ["", "## Pseudo labels per round", "", intro, "", *_table(header, rows)]


def _overview(eval_dirs: dict[str, Path], path: Path) -> bool:
    """One figure of the run: per stage, the first pictured test view's depth and error maps and the fused
    cloud seen from its camera beside the photograph. False when the evaluation pictured no view."""
    rows = {}
    for stage, folder in eval_dirs.items():
        clouds = sorted(folder.glob("*_cloud_*.png"))
        if not clouds:
            continue
        scan, view = clouds[0].stem.rsplit("_cloud_", 1)
        maps = [(name, folder / "maps" / scan / f"{view}_{name}.png") for name in ("depth", "error")]
        rows[stage] = [(name, read_image(p)) for name, p in maps if p.is_file()]
        rows[stage].append(("photo | fused cloud", read_image(clouds[0])))
    if not rows:
        return False
    save_figure(picture_grid(rows), path)
    return True


def _pictures(run_dir: Path, eval_dirs: dict[str, Path]) -> list[str]:
    """Each stage's fused-cloud pictures and the depth maps of the same views (written by the
    evaluation), linked relative to the report."""
    # a stage evaluated elsewhere (a control arm taken from another run) has no pictures here: no heading
    rows = [
        (s, folder, pictures) for s, folder in eval_dirs.items() if (pictures := sorted(folder.glob("*_cloud_*.png")))
    ]
    if not rows:
        return []
    clouds = ["", "## Fused clouds", "", "Each test scan's fused cloud seen from a test camera, per stage.", ""]
    depths = []
    for stage, folder, pictures in rows:
        clouds += [f"**{stage}**", ""] + [f"![{stage} {p.stem}]({p.relative_to(run_dir)})" for p in pictures] + [""]
        maps = [
            folder / "maps" / scan / f"{view}_depth.png"
            for scan, view in (p.stem.rsplit("_cloud_", 1) for p in pictures)
        ]
        maps = [m for m in maps if m.is_file()]
        if maps:
            depths += (
                [f"**{stage}**", ""]
                + [f"![{stage} {m.parent.name} {m.stem}]({m.relative_to(run_dir)})" for m in maps]
                + [""]
            )
    if depths:
        intro = "The predicted depth of the same test views, per stage (near: bright)."
        depths = ["", "## Depth maps", "", intro, "", *depths]
    return clouds + depths


def write_pipeline_report(
    run_dir: Path,
    metrics: dict,
    stages: Sequence[str],
    rounds: int,
    thresholds: Sequence[float],
    eval_dirs: dict[str, Path] | None = None,
) -> Path:
    """``run_dir/report.md``; ``eval_dirs``: each stage's evaluation folder (default ``run_dir/eval/<stage>``)."""
    within = [threshold_name(t) for t in thresholds]
    fscores = sorted({k.split("/", 2)[2] for k in metrics if k.count("/") == 2 and "/pcd/fscore_" in k})
    lines = [f"# Self-supervised CVP-MVSNet: {run_dir.name}", *_headline(metrics, stages)]
    header = ["stage", "depth abs err", "bias: mean", "median", *(f"within {t:g}" for t in thresholds)]
    header += ["test depth abs err", "test bias: median"]
    header += ["acc", "comp", "overall", *(f"f-score@{f.split('_', 1)[1]}" for f in fscores or ["fscore_"])]
    header += ["T&T precision", "T&T recall", "T&T f-score"]
    rows = []
    for stage in stages:
        m = {k[len(stage) + 1 :]: v for k, v in metrics.items() if k.startswith(f"{stage}/")}
        row = [stage, _fmt(m.get("depth/abs_err")), _fmt(m.get("depth/bias")), _fmt(m.get("depth/median_bias"))]
        row += [_fmt(m.get(f"depth/{w}"), True) for w in within]
        row += [_fmt(m.get("test/depth/abs_err")), _fmt(m.get("test/depth/median_bias"))]
        row += [_fmt(m.get(f"pcd/{k}")) for k in ("acc", "comp", "overall")]
        row += [_fmt(m.get(f"pcd/{f}" if fscores else "pcd/fscore"), True) for f in fscores or ["fscore"]]
        row += [_fmt(m.get(f"tnt/{k}"), True) for k in ("precision", "recall", "fscore")]
        rows.append(row)
    if any(cell != "–" for row in rows for cell in row[1:]):  # some stage has a score against ground truth
        lines += ["", "## Models per stage", "", "Held-out views (depth, scene units) and test scans (fused cloud: DTU"]
        lines += ["protocol, or Tanks and Temples where the scans have its ground truth). Bias: the mean and the"]
        lines += ["median of depth - truth; below 0, nearer the camera.", "", *_table(header, rows)]
    lines += _regions_table(metrics, stages)
    lines += _unseen_table(metrics, stages)
    lines += _gt_free_table(metrics, stages)
    lines += _pseudo_table(metrics, rounds, thresholds)
    if len(stages) > 1:
        lines += ["", "![metrics per stage](report_stages.png)"]
        save_figure(_stage_figure(metrics, stages), run_dir / "report_stages.png")
    eval_dirs = eval_dirs or {s: run_dir / "eval" / s for s in stages}
    if _overview(eval_dirs, run_dir / "report_overview.png"):
        lines += ["", "![one test view per stage](report_overview.png)"]
    lines += _pictures(run_dir, eval_dirs)
    timings = sorted((k, v) for k, v in metrics.items() if "time/" in k and isinstance(v, (int, float)))
    lines += ["", "## Time", ""]
    lines += _table(["stage", "seconds"], [[k.replace("time/", "").removesuffix("_s"), f"{v:.1f}"] for k, v in timings])
    path = run_dir / "report.md"
    with atomic_write(path, "w") as f:
        f.write("\n".join(lines) + "\n")
    return path

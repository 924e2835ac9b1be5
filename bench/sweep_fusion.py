"""Test-time fusion variants on the depth maps a pipeline (or task=eval) run already wrote.

Re-fuses every stage's test-scan depth and confidence maps (``<run>/eval/<stage>/maps/<scan>/``)
with each variant of the fusion primitive (:class:`mvsself.recon.ConsistencyFilter`) and scores
the clouds with the DTU protocol: no network runs, so a variant costs seconds. The cameras,
images, pairs and ground truth come from the run's own composed config (``<run>/config.yaml``).

    python bench/sweep_fusion.py outputs/pipeline/<date>_<time>
    python bench/sweep_fusion.py RUN --variants ours,fusibile      # names from VARIANTS below
    python bench/sweep_fusion.py RUN --stages init,iter2 --out sweep.csv
    python bench/sweep_fusion.py RUN --oracle        # one more stage: the test views' true depths

Prints one markdown row per (variant, stage, scan): points, accuracy, completeness, overall and
f-scores, and the variant's mean over scans below; ``--out`` also writes them as CSV. ``--oracle``
fuses the test views' ground-truth depths (confidence 1) as a stage named ``oracle``: what the
fusion and the protocol give at that image size with perfect depth, the scale a stage's gain reads against.
"""

from __future__ import annotations

import argparse
import csv
import sys
import time
from pathlib import Path

import hydra
import numpy as np
from omegaconf import OmegaConf

from mvsself.eval.dtu import evaluate_dtu_cloud, load_dtu_ground_truth
from mvsself.eval.fusion import ViewPrediction, fuse_predictions
from mvsself.io import read_pfm
from mvsself.recon import ConsistencyFilter

# Each variant: ConsistencyFilter arguments. r_max relative = a fraction of the depth.
VARIANTS = {
    "concat_1pct": dict(r_max=0.01, relative=True, n_min=2, n_neighbors=10),
    "avg_1pct": dict(r_max=0.01, relative=True, n_min=2, n_neighbors=10, average=True),
    "avg_2pct": dict(r_max=0.02, relative=True, n_min=2, n_neighbors=10, average=True),
    "avg_1pct_n1": dict(r_max=0.01, relative=True, n_min=1, n_neighbors=10, average=True),
    "avg_1pct_n3": dict(r_max=0.01, relative=True, n_min=3, n_neighbors=10, average=True),
    "avg_1pct_conf0.3": dict(r_max=0.01, relative=True, n_min=2, n_neighbors=10, average=True, min_confidence=0.3),
    "avg_1pct_all": dict(r_max=0.01, relative=True, n_min=2, n_neighbors=None, average=True),
    "avg_0.5pct": dict(r_max=0.005, relative=True, n_min=2, n_neighbors=10, average=True),
    "avg_0.25pct": dict(r_max=0.0025, relative=True, n_min=2, n_neighbors=10, average=True),
    "avg_unique_0.5pct": dict(r_max=0.005, relative=True, n_min=2, n_neighbors=10, average=True, unique=True),
    "mvsnet": dict(r_max=0.01, relative=True, pixel_max=1.0, n_min=2, n_neighbors=10, average=True),
    "mvsnet_conf": dict(
        r_max=0.01, relative=True, pixel_max=1.0, n_min=2, n_neighbors=10, average=True, min_confidence=0.5
    ),
    "fusibile": dict(
        r_max=None, disparity_max=0.13, n_min=2, n_neighbors=None, average=True, unique=True, min_confidence=0.8
    ),
    "fusibile_noconf": dict(r_max=None, disparity_max=0.13, n_min=2, n_neighbors=None, average=True, unique=True),
    "disp_0.25": dict(r_max=None, disparity_max=0.25, n_min=2, n_neighbors=10, average=True),
}


def stage_views(maps_dir: Path | None, dataset, scene_name: str) -> dict[int, ViewPrediction]:
    """The maps of ``maps_dir`` as fusion inputs; ``None``: the samples' ground-truth depths (the oracle)."""
    views = {}
    for i, key in enumerate(dataset.keys):
        if dataset.scenes[key.scene].name != scene_name:
            continue
        sample = dataset[i]
        if maps_dir is None:
            depth = sample["depth"].numpy()
            confidence = (depth > 0).astype(np.float32)
        else:
            stem = maps_dir / f"{key.ref_view:08d}"
            depth, confidence = read_pfm(f"{stem}_depth.pfm"), read_pfm(f"{stem}_conf.pfm")
        views[key.ref_view] = ViewPrediction(
            depth,
            confidence,
            sample["intrinsics"][0].double().numpy(),
            sample["extrinsics"][0].double().numpy(),
            sample["images"][0].permute(1, 2, 0).numpy(),
        )
    return views


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", type=Path, help="a pipeline or task=eval run folder (with config.yaml and eval/)")
    parser.add_argument("--variants", default=",".join(VARIANTS), help=f"comma-separated, from {list(VARIANTS)}")
    parser.add_argument("--stages", default=None, help="comma-separated stage folders under eval/ (default: all)")
    parser.add_argument("--out", type=Path, default=None, help="also write the rows to this CSV file")
    parser.add_argument("--oracle", action="store_true", help="add the test views' ground-truth depths as a stage")
    args = parser.parse_args(argv)

    cfg = OmegaConf.load(args.run / "config.yaml")
    datamodule = hydra.utils.instantiate(cfg.data)
    datamodule.setup()
    sizes = {"image_size": cfg.eval.image_size} if cfg.eval.get("image_size") else {}
    dataset = datamodule.dataset("test", **sizes, **({"depth_source": "gt"} if args.oracle else {}))
    stages = (
        args.stages.split(",") if args.stages else sorted(p.name for p in (args.run / "eval").iterdir() if p.is_dir())
    )
    if args.oracle and "oracle" not in stages:
        stages.append("oracle")
    unknown = [v for v in args.variants.split(",") if v not in VARIANTS]
    if unknown:
        sys.exit(f"unknown variants {unknown}; known: {list(VARIANTS)}")
    rows, cache = [], {}
    for scene in datamodule.scenes("test"):
        gt = scene.eval_gt
        if gt.points is None:
            continue
        cache[scene.name] = load_dtu_ground_truth(gt)
        for stage in stages:
            maps_dir = None if stage == "oracle" and args.oracle else args.run / "eval" / stage / "maps" / scene.name
            if maps_dir is not None and not maps_dir.is_dir():
                continue
            views = stage_views(maps_dir, dataset, scene.name)
            for name in args.variants.split(","):
                start = time.perf_counter()
                cloud, _ = fuse_predictions(views, scene.pairs, ConsistencyFilter(**VARIANTS[name]))
                fused_s = time.perf_counter() - start
                scores = evaluate_dtu_cloud(
                    cloud.points, cache[scene.name], cfg.eval.pcd_thresholds, cfg.eval.reduce_spacing, cfg.eval.max_dist
                )
                row = {"variant": name, "stage": stage, "scan": scene.name, "points": len(cloud.points)}
                row |= {k.removeprefix("pcd/"): v for k, v in scores.items() if not k.startswith("pcd/n_")}
                row["fuse_s"] = fused_s
                rows.append(row)
                print(" | ".join(f"{v:.4g}" if isinstance(v, float) else str(v) for v in row.values()), flush=True)
    if not rows:
        sys.exit(f"no test maps with DTU ground truth under {args.run / 'eval'}")
    keys = list(rows[0])
    print("\n| " + " | ".join(keys) + " |\n|" + "---|" * len(keys))
    for row in rows:
        print("| " + " | ".join(f"{row[k]:.4g}" if isinstance(row[k], float) else str(row[k]) for k in keys) + " |")
    if args.out:
        with open(args.out, "w", newline="") as f:
            writer = csv.DictWriter(f, keys)
            writer.writeheader()
            writer.writerows(rows)
    print("\nmean overall per variant and stage:")
    for name in dict.fromkeys(r["variant"] for r in rows):
        cells = []
        for stage in stages:
            values = [r["overall"] for r in rows if r["variant"] == name and r["stage"] == stage]
            if values:
                cells.append(f"{stage} {np.mean(values):.4f}")
        print(f"  {name:>20}: " + ", ".join(cells))


if __name__ == "__main__":
    main()

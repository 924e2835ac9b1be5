"""Which pixels the test-time filter keeps, by region, and the truth's own depths through the same filter.

For each evaluation folder (a ``task=eval`` run's ``eval/``, a pipeline's ``eval/<stage>`` or their
``unseen/``) and each test scan it holds maps of (``maps/<scan>/*_depth.pfm``), runs the evaluation's
consistency filter (:class:`~mvsself.recon.filter.ConsistencyFilter` with the ``eval.consistency`` of
``--config``, a run's ``config.yaml``, or else of ``conf/eval/default.yaml``) over the saved depth maps, and
prints for each region (object silhouettes, object insides, the background at depth edges and inside, as
:mod:`mvsself.eval.regions` draws them) the share of the pixels with ground truth that the filter keeps and the
mean absolute error of their fused depths. The same scan's true depths through the same filter (confidence 1)
are the ceiling: what the filter keeps of a perfect model. The scan's folder in the test layout (``cams/``,
``depths/``, ``masks/``, ``pair.txt``) is ``--test-root/<scan>``. Seconds a scan; no network runs.

    python bench/fusion_regions.py outputs/pipeline/<run>/eval/init outputs/pipeline/<run>/eval/iter2 \\
        --test-root data/synthetic/test
    python bench/fusion_regions.py <run>/eval/iter2/unseen --test-root data/synthetic_unseen/test
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from omegaconf import OmegaConf

import mvsself.conf
from mvsself.eval.gt_free import resize_mask
from mvsself.eval.regions import view_regions
from mvsself.io import read_cam_file, read_mask, read_pair_file, read_pfm
from mvsself.recon.filter import ConsistencyFilter

EVAL_DEFAULTS = Path(mvsself.conf.__file__).parent / "eval" / "default.yaml"
REGIONS = ("silhouettes", "object insides", "background edges", "background insides")


def crossed_regions(gt: np.ndarray, objects: np.ndarray) -> dict[str, np.ndarray]:
    """:func:`~mvsself.eval.regions.view_regions`' masks and edges crossed: the four parts of a view's pixels."""
    r = view_regions(gt, objects)
    return {
        "silhouettes": r["silhouettes"],
        "object insides": r["objects"] & r["interior"],
        "background edges": r["background"] & r["edges"],
        "background insides": r["background"] & r["interior"],
    }


def kept_by_region(maps: dict, truths: dict, regions: dict, pairs: dict, check: ConsistencyFilter) -> dict:
    """Region -> (share of its pixels kept, mean absolute error of the kept fused depths)."""
    fused = check.fuse_scene(maps, pairs)
    out = {}
    for region in REGIONS:
        total, errors = 0, []
        for v, gt in truths.items():
            where = regions[v][region]
            kept = fused[v].emitted & where
            total += int(where.sum())
            errors.append(np.abs(fused[v].depth - gt)[kept])
        error = np.concatenate(errors)
        out[region] = (error.size / max(total, 1), float(error.mean()) if error.size else float("nan"))
    return out


def scan_rows(maps_dir: Path, scene_dir: Path, check: ConsistencyFilter) -> dict[str, dict]:
    maps, truths, regions = {}, {}, {}
    for path in sorted(maps_dir.glob("*_depth.pfm")):
        v = int(path.name[:8])
        camera = read_cam_file(scene_dir / "cams" / f"{v:08d}_cam.txt")
        depth, gt = read_pfm(path), read_pfm(scene_dir / "depths" / f"{v:08d}.pfm")
        if gt.shape != depth.shape:
            raise ValueError(f"{path}: {depth.shape[::-1]} against the truth's {gt.shape[::-1]} in {scene_dir}")
        confidence = read_pfm(path.with_name(path.name.replace("_depth", "_conf")))
        maps[v] = (depth, camera.K, camera.cam_T_world, confidence)
        truths[v] = gt
        regions[v] = crossed_regions(gt, resize_mask(read_mask(scene_dir / "masks" / f"{v:08d}.png"), gt.shape))
    pairs = {
        v: [(u, s) for u, s in ranked if u in maps] for v, ranked in read_pair_file(scene_dir / "pair.txt").items()
    }
    pairs = {v: ranked for v, ranked in pairs.items() if v in maps}
    ceiling = {v: (truths[v], *maps[v][1:3], np.ones_like(truths[v])) for v in maps}
    return {
        "model": kept_by_region(maps, truths, regions, pairs, check),
        "truth": kept_by_region(ceiling, truths, regions, pairs, check),
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("eval_dirs", type=Path, nargs="+", help="evaluation folders, each with maps/<scan>/")
    parser.add_argument("--test-root", type=Path, required=True, help="the scans' test layout (<root>/<scan>/)")
    parser.add_argument("--config", type=Path, help="a run's config.yaml, whose eval.consistency to use")
    args = parser.parse_args(argv)
    consistency = (
        OmegaConf.load(args.config).eval.consistency if args.config else OmegaConf.load(EVAL_DEFAULTS).consistency
    )
    check = ConsistencyFilter(**OmegaConf.to_container(consistency, resolve=True))
    print(f"the filter: {check}")
    header = " | ".join(f"{r}: kept / error" for r in REGIONS)
    print(f"| folder | scan | depths | {header} |\n|" + "---|" * (3 + len(REGIONS)))
    for folder in args.eval_dirs:
        for maps_dir in sorted(p for p in (folder / "maps").iterdir() if p.is_dir()):
            rows = scan_rows(maps_dir, args.test_root / maps_dir.name, check)
            for name, row in rows.items():
                cells = " | ".join(f"{100 * kept:.1f} % / {error:.2f}" for kept, error in (row[r] for r in REGIONS))
                print(f"| {folder} | {maps_dir.name} | {name} | {cells} |")


if __name__ == "__main__":
    main()

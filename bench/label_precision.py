"""How precise are a run's pseudo labels, next to the depths they were made from?

For every round of a finished run (``<run>/pseudo/round<k>/``) and every training view with ground
truth, compares three depth maps at the label size on the pixels all three cover:

- ``model``: the HRR depths the round inferred (``infer/``), resampled to the label size;
- ``fused``: the filter stage's output (``filter/``), the depths the consistency test kept, averaged;
- ``label``: the pseudo labels the network trained on (``labels/``, the rendered surface).

and each on its own support. Prints the mean and median absolute error, the signed bias, and the
share within 0.5, 1 and 2 scene units: the fine precision a cloud's accuracy and f-score@0.5 depend on.
A negative bias is a depth nearer the camera than the truth. ``--regions`` splits every map's own
support into pixels near a depth edge of the truth (a depth step over ``--edge-step`` of the depth
within ``--edge-radius`` pixels) and the rest: is the error where surfaces meet, or everywhere?

    python bench/label_precision.py outputs/pipeline/<date>_<time> [--regions]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import hydra
import numpy as np
from omegaconf import OmegaConf
from scipy.ndimage import maximum_filter, minimum_filter

from mvsself.data.transforms import resize_depth
from mvsself.io import read_pfm
from mvsself.pseudo import RoundLayout

THRESHOLDS = (0.5, 1.0, 2.0)


def summarise(errors: np.ndarray) -> dict[str, float]:
    if errors.size == 0:
        return {"pixels": 0}
    absolute = np.abs(errors)
    out = {"pixels": int(errors.size), "mean": absolute.mean(), "median": np.median(absolute)}
    out |= {"bias": errors.mean(), "median bias": np.median(errors)}
    out |= {f"<={t:g}": float((absolute <= t).mean()) for t in THRESHOLDS}
    return out


def near_edges(gt: np.ndarray, radius: int, step: float) -> np.ndarray:
    """Pixels within ``radius`` of a depth step of the truth larger than ``step`` times its depth (or a hole)."""
    size = 2 * radius + 1
    valid = gt > 0
    high = maximum_filter(np.where(valid, gt, 0), size=size)
    low = minimum_filter(np.where(valid, gt, np.inf), size=size)
    holes = minimum_filter(valid.astype(np.uint8), size=size) == 0
    return holes | (high - low > step * np.where(valid, gt, high))


def round_maps(round_: RoundLayout, scene, view: int, label: np.ndarray) -> dict[str, np.ndarray]:
    """The view's label and, at its size, the round's model and fused depths (where the filter wrote them)."""
    size = (label.shape[1], label.shape[0])
    maps = {"label": label}
    maps["model"] = resize_depth(read_pfm(round_.inferred(scene.name, view).depth), size)
    fused = round_.filtered(scene.name, view)
    if fused.is_file():
        maps["fused"] = resize_depth(read_pfm(fused), size)
    return maps


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", type=Path, help="a pipeline or task=self_train run folder (with config.yaml)")
    parser.add_argument("--regions", action="store_true", help="split each map's support: near depth edges, rest")
    parser.add_argument("--edge-radius", type=int, default=2, help="pixels (at the label size) around an edge")
    parser.add_argument("--edge-step", type=float, default=0.02, help="a depth step, as a share of the depth")
    args = parser.parse_args(argv)
    cfg = OmegaConf.load(args.run / "config.yaml")
    datamodule = hydra.utils.instantiate(cfg.data)
    datamodule.setup()
    rounds = sorted((args.run / "pseudo").glob("round*"), key=lambda p: int(p.name.removeprefix("round")))
    for round_dir in rounds:
        shared: dict[str, list] = {}
        own: dict[str, list] = {}
        regions: dict[str, dict[str, list]] = {}
        for scene in datamodule.scenes("train"):
            for v in sorted(scene.pairs):
                label_path = RoundLayout(round_dir).label(scene.name, v)
                if scene.views[v].depth is None or not label_path.is_file():
                    continue
                label = read_pfm(label_path)
                gt = resize_depth(read_pfm(scene.views[v].depth), (label.shape[1], label.shape[0]))
                maps = round_maps(RoundLayout(round_dir), scene, v, label)
                every = gt > 0
                for depth in maps.values():
                    every &= depth > 0
                edges = near_edges(gt, args.edge_radius, args.edge_step) if args.regions else None
                for name, depth in maps.items():
                    shared.setdefault(name, []).append((depth - gt)[every])
                    mine = (depth > 0) & (gt > 0)
                    own.setdefault(name, []).append((depth - gt)[mine])
                    if edges is not None:
                        for region, where in (("near edges", edges), ("away from edges", ~edges)):
                            regions.setdefault(region, {}).setdefault(name, []).append((depth - gt)[mine & where])
        print(f"\n## {args.run.name} {round_dir.name}")
        print("| map | support | pixels | mean | median | bias | median bias | <=0.5 | <=1 | <=2 |\n|" + "---|" * 10)
        for support, table in (("shared", shared), ("own", own), *regions.items()):
            for name, parts in table.items():
                s = summarise(np.concatenate(parts).astype(np.float64))
                keys = ("mean", "median", "bias", "median bias", "<=0.5", "<=1", "<=2")
                cells = [f"{s.get(k, 0):.3f}" for k in keys]
                print(f"| {name} | {support} | {s['pixels']} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()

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
``--objects`` (the built-in generator's data only) splits it into the objects and the ground, from the
generator's own geometry ray-cast into each training view. ``--support`` splits the labels by how far (pixels,
chessboard, at the label size) each lies from the view's own fused depths: where the surface Poisson spans over
a hole is all a label has (``pseudo.labels.support_px`` keeps the labels within that many pixels). ``--check``
splits the labels by what the photometric check (``pseudo/check=photometric``, :mod:`mvsself.recon.photo_check`,
its default values) makes of them, kept or dropped: of a run that kept every label, what the check would drop.

    python bench/label_precision.py outputs/pipeline/<date>_<time> [--regions] [--objects] [--support] [--check]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import hydra
import numpy as np
import torch
from omegaconf import OmegaConf
from scipy.ndimage import distance_transform_cdt, maximum_filter, minimum_filter

from mvsself.data.synthetic.generator import GeneratorConfig, build_rig, objects_seen, scan_objects
from mvsself.data.synthetic.textures import load_texture_photo
from mvsself.data.transforms import resize_depth
from mvsself.geometry.cameras import scale_intrinsics
from mvsself.io import read_pfm
from mvsself.pseudo import RoundLayout
from mvsself.pseudo.labeler import round_light
from mvsself.pseudo.stages import scene_photographs
from mvsself.recon import PhotometricCheck
from mvsself.recon.render import RaycastScene
from mvsself.recon.shift import gray_images

THRESHOLDS = (0.5, 1.0, 2.0)
SUPPORT_BINS = {"0": (0, 0), "1": (1, 1), "2": (2, 2), "3-4": (3, 4), "5+": (5, np.inf)}  # pixels from the fused depths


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


class ObjectMasks:
    """Each training view's objects (every surface but the ground) from the generator's own scene, ray-cast at a
    given size: the split the test layout's masks give the test scans, for the training scans."""

    def __init__(self, generator: dict) -> None:
        generator = {k: v for k, v in generator.items() if k != "_target_"}
        self.cfg = GeneratorConfig(**generator)
        self.cameras = build_rig(self.cfg).cameras
        self.photos = [load_texture_photo(name) for name in self.cfg.texture_photos]
        self.scenes: dict[str, RaycastScene] = {}

    def __call__(self, scene: str, view: int, size: tuple[int, int]) -> np.ndarray:
        if scene not in self.scenes:  # the views come scene by scene: only the last one is kept
            objects = scan_objects(self.cfg, int(scene.removeprefix("scan")), self.photos)
            self.scenes = {scene: RaycastScene([o.mesh for o in objects])}
        camera = self.cameras[view]
        w, h = self.cfg.image_size
        K = scale_intrinsics(torch.from_numpy(camera.K), size[0] / w, size[1] / h).numpy()
        return objects_seen(self.scenes[scene].cast(K, camera.cam_T_world, *size))


def support_distance(fused: np.ndarray) -> np.ndarray:
    """Each pixel's chessboard distance (pixels) to the nearest pixel with a fused depth (0: has one)."""
    return distance_transform_cdt(fused <= 0, metric="chessboard")


def round_maps(round_: RoundLayout, scene, view: int, label: np.ndarray) -> dict[str, np.ndarray]:
    """The view's label and, at its size, the round's model and fused depths (where the filter wrote them)."""
    size = (label.shape[1], label.shape[0])
    maps = {"label": label}
    maps["model"] = resize_depth(read_pfm(round_.inferred(scene.name, view).depth), size)
    fused = round_.filtered(scene.name, view)
    if fused.is_file():
        maps["fused"] = resize_depth(read_pfm(fused), size)
    return maps


def print_shares(title: str, table: dict[str, list]) -> None:
    """A table of ``table``'s parts (label - truth errors): each one's share of all, mean, median bias, <=2."""
    if not table:
        return
    total = sum(np.concatenate(parts).size for parts in table.values())
    print(f"\n| {title} | share | mean | median bias | <=2 |\n|---|---|---|---|---|")
    for key, parts in table.items():
        s = summarise(np.concatenate(parts).astype(np.float64))
        if s["pixels"]:
            cells = f"{s['mean']:.2f} | {s['median bias']:+.2f} | {100 * s['<=2']:.1f} %"
            print(f"| {key} | {100 * s['pixels'] / total:.1f} % | {cells} |")


def check_set(cfg) -> str:
    """The images the run's labels were inferred from: those the check matches on, as in the round."""
    return cfg.pseudo.callback.labeler.inference.image_set


def photographs(cfg, datamodule, scene) -> tuple[dict[int, torch.Tensor], dict]:
    """Every view's gray image of the check's set under the round's light (as the labeler chooses it), and its
    camera."""
    light = round_light(datamodule, datamodule.scenes("train"), cfg.pseudo.callback.labeler.inference.light)
    images, cameras = scene_photographs(scene, sorted(scene.views), check_set(cfg), light, "check")
    return gray_images(images), cameras


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", type=Path, help="a pipeline or task=self_train run folder (with config.yaml)")
    parser.add_argument("--regions", action="store_true", help="split each map's support: near depth edges, rest")
    parser.add_argument("--edge-radius", type=int, default=2, help="pixels (at the label size) around an edge")
    parser.add_argument("--edge-step", type=float, default=0.02, help="a depth step, as a share of the depth")
    parser.add_argument("--objects", action="store_true", help="split into objects and ground (built-in data only)")
    parser.add_argument("--support", action="store_true", help="the labels by distance from the view's fused depths")
    parser.add_argument("--check", action="store_true", help="the labels the photometric check keeps and drops")
    args = parser.parse_args(argv)
    cfg = OmegaConf.load(args.run / "config.yaml")
    if args.objects and "generator" not in cfg.data:
        parser.error(f"--objects needs the built-in generator's data; {args.run} trained on data.root={cfg.data.root}")
    objects = ObjectMasks(OmegaConf.to_container(cfg.data.generator, resolve=True)) if args.objects else None
    datamodule = hydra.utils.instantiate(cfg.data)
    datamodule.setup()
    rounds = sorted((args.run / "pseudo").glob("round*"), key=lambda p: int(p.name.removeprefix("round")))
    for round_dir in rounds:
        shared: dict[str, list] = {}
        own: dict[str, list] = {}
        regions: dict[str, dict[str, list]] = {}
        by_support: dict[str, list] = {}
        by_check: dict[str, list] = {}
        for scene in datamodule.scenes("train"):
            check_images = photographs(cfg, datamodule, scene) if args.check else None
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
                splits = {}
                if args.regions:
                    edges = near_edges(gt, args.edge_radius, args.edge_step)
                    splits |= {"near edges": edges, "away from edges": ~edges}
                if objects is not None:
                    on_object = objects(scene.name, v, (label.shape[1], label.shape[0]))
                    splits |= {"objects": on_object, "ground": ~on_object}
                for name, depth in maps.items():
                    shared.setdefault(name, []).append((depth - gt)[every])
                    mine = (depth > 0) & (gt > 0)
                    own.setdefault(name, []).append((depth - gt)[mine])
                    for region, where in splits.items():
                        regions.setdefault(region, {}).setdefault(name, []).append((depth - gt)[mine & where])
                if args.support and "fused" in maps:
                    distance = support_distance(maps["fused"])
                    labelled = (label > 0) & (gt > 0)
                    parts = {"": labelled}
                    if objects is not None:
                        parts = {"objects, ": labelled & on_object, "ground, ": labelled & ~on_object}
                    for part, where in parts.items():
                        for bin_name, (low, high) in SUPPORT_BINS.items():
                            near = (distance >= low) & (distance <= high)
                            by_support.setdefault(f"{part}{bin_name} px", []).append((label - gt)[where & near])
                if check_images is not None:
                    gray, cameras = check_images
                    sources = [s for s, _ in scene.pairs[v]]
                    dropped = PhotometricCheck(image_set=check_set(cfg)).contradicted(label, v, gray, cameras, sources)
                    labelled = (label > 0) & (gt > 0)
                    parts = {"all": labelled}
                    if objects is not None:
                        parts = {"objects": labelled & on_object, "ground": labelled & ~on_object}
                    for part, where in parts.items():
                        by_check.setdefault(f"{part}, kept", []).append((label - gt)[where & ~dropped])
                        by_check.setdefault(f"{part}, dropped", []).append((label - gt)[where & dropped])
        print(f"\n## {args.run.name} {round_dir.name}")
        print("| map | support | pixels | mean | median | bias | median bias | <=0.5 | <=1 | <=2 |\n|" + "---|" * 10)
        for support, table in (("shared", shared), ("own", own), *regions.items()):
            for name, parts in table.items():
                s = summarise(np.concatenate(parts).astype(np.float64))
                keys = ("mean", "median", "bias", "median bias", "<=0.5", "<=1", "<=2")
                cells = [f"{s.get(k, 0):.3f}" for k in keys]
                print(f"| {name} | {support} | {s['pixels']} | " + " | ".join(cells) + " |")
        print_shares("labels from the fused depths", by_support)
        print_shares("labels, photometric check", by_check)


if __name__ == "__main__":
    main()

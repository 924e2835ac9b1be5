"""How sharply the unsupervised loss and the labels' photometric shift see a depth offset that every view shares.

On the ground truth of a run's training views (the test light), moved by one shared shift ``delta`` (scene
units) over ``--range``: the unsupervised loss of the run's config (``conf/loss``, depth warping by the truth +
``delta`` of the ``--loss-image-set`` images, by default the training's, with the training's ``n_src_views``)
and the cost the labels' shift minimises (``recon/shift.py``: 1 - ZNCC on the ``--image-set`` images,
``pseudo/shift=photometric``'s defaults). Per scene it prints where each curve is lowest (between grid points
by a parabola) and how much it rises at ``delta = +-1`` and ``+-3`` units against its value at 0 (a percentage
of it). A loss that rises by a fraction of a percent over a millimetre cannot hold a network to the surface
along the rays; a minimum away from 0 is the offset the criterion itself prefers.

    python bench/shift_sensitivity.py RUN                 # RUN: a run folder (its config.yaml)
    python bench/shift_sensitivity.py RUN --every 3 --threads 1
    python bench/shift_sensitivity.py RUN --every 3 --threads 1 --loss-image-set hr   # the loss at the HRR size
"""

from __future__ import annotations

import argparse
from pathlib import Path
from types import SimpleNamespace

import hydra
import numpy as np
import torch
from omegaconf import OmegaConf

from mvsself.data.dataset import view_image
from mvsself.data.transforms import resize_camera, resize_depth
from mvsself.io import read_pfm
from mvsself.recon.shift import PhotometricShift, parabola_minimum


def rise(shifts: np.ndarray, cost: np.ndarray, at: float) -> float:
    """Percent above the cost at 0, the mean of the cost at -at and +at."""
    zero = np.interp(0.0, shifts, cost)
    return float(100 * ((np.interp(-at, shifts, cost) + np.interp(at, shifts, cost)) / 2 - zero) / zero)


def loss_curve(loss, dataset, indices: list[int], shifts: np.ndarray) -> np.ndarray:
    """The mean unsupervised loss over ``indices`` at each shared shift of the truth."""
    total = np.zeros(len(shifts))
    for i in indices:
        sample = dataset[i]
        truth = sample["depth"][None]
        base = torch.where(truth > 0, truth, truth[truth > 0].median())  # a pixel without truth at the median
        images, intrinsics = [sample["images"][None]], [sample["intrinsics"][None]]
        for j, delta in enumerate(shifts):
            output = SimpleNamespace(depths=[base + float(delta)], images=images, intrinsics=intrinsics)
            with torch.no_grad():
                total[j] += float(loss(output, sample["extrinsics"][None])["total"])
    return total / max(len(indices), 1)


def zncc_curve(scene, views: list[int], light: int, image_set: str, training_size, shifts: np.ndarray) -> np.ndarray:
    """The labels' shift cost of the truth at the training size of ``views`` (every view a source), on the grid
    ``shifts``."""
    depths, images, cameras = {}, {}, {}
    for v, view in scene.views.items():
        if v in views:
            camera = resize_camera(view.camera, training_size) if training_size else view.camera
            depths[v] = resize_depth(read_pfm(view.depth), camera.image_size)
        images[v], cameras[v] = view_image(view, light, image_set)
    step = shifts[1] - shifts[0]
    steps = (len(shifts) - 1) // 2
    criterion = PhotometricShift(max_shift=steps * step, steps=steps, image_set=image_set)
    return np.array(criterion.estimate(depths, images, cameras, scene.pairs, 1.0).cost)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", type=Path, help="a run folder: its config.yaml gives the data and the loss")
    parser.add_argument("--range", type=float, default=3.0, help="the largest shift, scene units")
    parser.add_argument("--step", type=float, default=0.25, help="the grid step, scene units")
    parser.add_argument("--every", type=int, default=1, help="every n-th training view")
    parser.add_argument("--image-set", default="hr", choices=("hr", "train"), help="the ZNCC's images")
    parser.add_argument("--loss-image-set", default="train", choices=("hr", "train"), help="the loss's images")
    parser.add_argument("--threads", type=int, default=None)
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    cfg = OmegaConf.load(args.run / "config.yaml")
    datamodule = hydra.utils.instantiate(cfg.data)
    datamodule.setup()
    loss = hydra.utils.instantiate(cfg.loss, synthesis="depth")
    light = int(cfg.data.lights.test[0]) if cfg.data.get("lights") and cfg.data.lights.get("test") else -1
    n_src = int(cfg.data.n_src_views.train)
    dataset = datamodule.dataset(
        "train", n_src_views=n_src, image_set=args.loss_image_set, depth_source="gt", lights=[light]
    )
    steps = round(args.range / args.step)
    shifts = args.step * np.arange(-steps, steps + 1)
    print(f"{args.run}: shared shifts of the truth over +-{args.range:g} units, light {light}")
    print(f"{'scene':<10} {'criterion':<34} {'lowest at':>10} {'rise +-1':>10} {'rise +-3':>10}")
    for s, scene in enumerate(dataset.scenes):
        indices = [i for i, key in enumerate(dataset.keys) if key.scene == s][:: args.every]
        views = sorted({dataset.keys[i].ref_view for i in indices})
        curves = {
            f"unsupervised loss ({args.loss_image_set}, {n_src} src)": loss_curve(loss, dataset, indices, shifts),
            f"labels' shift, 1 - ZNCC ({args.image_set})": zncc_curve(
                scene, views, light, args.image_set, datamodule.training_size(), shifts
            ),
        }
        for name, cost in curves.items():
            print(
                f"{scene.name:<10} {name:<34} {parabola_minimum(shifts, cost):>+10.3f} "
                f"{rise(shifts, cost, 1.0):>9.2f}% {rise(shifts, cost, 3.0):>9.2f}%"
            )


if __name__ == "__main__":
    main()

"""Which way a model's depths lean: signed errors against the truth and, optionally, against a round's labels.

Runs a checkpoint over every ``--every``-th sample of a split (all lights) at the data's training size
and prints the median and mean of depth - truth (negative: nearer the camera), the median absolute error
and the share within 2 scene units; with ``--labels`` the same against those pseudo labels, on the pixels
both cover. ``--train-mode`` keeps batch norm on each sample's own statistics (as in training).
``--per-level`` adds every pyramid level's depth against the truth at that level (its block means, as
the pseudo-label loss takes them): where in the coarse-to-fine chain a bias appears.

    python bench/model_bias.py RUN RUN/checkpoints/iter1.pt --split train --labels RUN/pseudo/round1/labels
    python bench/model_bias.py RUN RUN/checkpoints/unsup_final.pt --split val
"""

from __future__ import annotations

import argparse
from pathlib import Path

import hydra
import numpy as np
import torch
from omegaconf import OmegaConf

from mvsself.data.dataset import pseudo_label_path
from mvsself.io import read_pfm
from mvsself.losses.pseudo import label_at
from mvsself.models import load_weights
from mvsself.models.batch import inference_mode, predict_sample


def describe(errors: np.ndarray) -> str:
    absolute = np.abs(errors)
    return (
        f"median {np.median(errors):+.3f}  mean {errors.mean():+.3f}  |e| median {np.median(absolute):.3f}  "
        f"within 2 {100 * (absolute <= 2).mean():.1f} %  ({errors.size} pixels)"
    )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", type=Path, help="a run folder: its config.yaml gives the data and the model")
    parser.add_argument("ckpt", type=Path)
    parser.add_argument("--split", default="val", choices=("train", "val", "test"))
    parser.add_argument("--labels", type=Path, default=None, help="a round's labels/ folder (train split)")
    parser.add_argument("--levels", type=int, default=None, help="pyramid levels (default: the model's)")
    parser.add_argument("--every", type=int, default=4, help="every n-th sample")
    parser.add_argument("--train-mode", action="store_true", help="batch norm on each sample's statistics")
    parser.add_argument("--per-level", action="store_true", help="each pyramid level against the truth")
    args = parser.parse_args(argv)
    cfg = OmegaConf.load(args.run / "config.yaml")
    datamodule = hydra.utils.instantiate(cfg.data)
    datamodule.setup()
    net = hydra.utils.instantiate(cfg.model)
    load_weights(net, args.ckpt)
    dataset = datamodule.dataset(args.split, n_src_views=2, image_set="train", depth_source="gt")
    to_truth, to_labels = [], []
    per_level: dict[int, list] = {}
    with inference_mode(net, "off"), torch.no_grad():
        net.train(args.train_mode)
        for i in range(0, len(dataset), args.every):
            sample = dataset[i]
            out = predict_sample(net, sample, args.levels)
            depth = out.depth[0].float().numpy()
            truth = sample["depth"].numpy()
            if args.per_level:
                for level, level_depth in enumerate(out.depths):
                    target = label_at(sample["depth"][None], level_depth.shape[-2:])[0].numpy()
                    where = target > 0
                    per_level.setdefault(level, []).append((level_depth[0].float().numpy() - target)[where])
            covered = truth > 0
            if args.labels is not None:
                key = dataset.keys[i]
                label = read_pfm(pseudo_label_path(args.labels, dataset.scenes[key.scene].name, key.ref_view))
                covered &= label > 0
                to_labels.append((depth - label)[covered])
            to_truth.append((depth - truth)[covered])
    print(f"{args.ckpt} on {args.split}{' (batch norm in training mode)' if args.train_mode else ''}")
    print("  vs truth: ", describe(np.concatenate(to_truth).astype(np.float64)))
    if to_labels:
        print("  vs labels:", describe(np.concatenate(to_labels).astype(np.float64)))
    for level, errors in sorted(per_level.items(), reverse=True):
        print(f"  level {level}:  ", describe(np.concatenate(errors).astype(np.float64)))


if __name__ == "__main__":
    main()

"""Which way a model's depths lean, and where in the network the lean is made.

Runs a checkpoint over every ``--every``-th sample of each split at the data's training size, under the
same lights for every split (``--lights``, default the test light: the held-out views only have that
one), and prints the signed error depth - truth (negative: nearer the camera) as median, mean, median
absolute error and the share within 2 scene units, over the pixels with ground truth. Options:

* ``--bn running,batch``: batch norm outside training on the running statistics (PyTorch's eval mode)
  and on each sample's own statistics (``model.inference_batch_norm=batch``), side by side.
* ``--per-level``: every pyramid level against the truth at that level (its block means, as the
  pseudo-label loss takes them).
* ``--coarse``: the coarsest level's regression three ways against the same truth: the soft-argmax
  (the network's), the argmax plane, and the expectation renormalised within +-2 and +-4 planes of
  the argmax; and the soft-argmax's error binned by where the truth lies in the plane-sweep range
  ((truth - middle) / width): a pull towards the middle of the range shows as errors of opposite signs
  in the two halves.
* ``--centre-range``: sweep each sample over a range of the same width centred on its median true
  depth (a diagnostic with ground truth, never a method).
* ``--shift``: also each depth moved by its scene's photometric shift (:class:`~mvsself.recon.shift.PhotometricShift`,
  its defaults, as ``pseudo/shift=photometric`` and ``eval.shift`` choose it), read from the model's depths of
  every view of the scene under the first of ``--lights``: the lean that remains once a search without ground
  truth has taken out what the scene's photographs can see.
* ``--labels DIR`` (train split): the same errors against a round's pseudo labels, and against the truth
  split by whether a pixel has a label (where the model learns from labels and where nothing holds it).

    python bench/model_bias.py RUN RUN/checkpoints/unsup_final.pt --split train,val --bn running,batch --coarse
    python bench/model_bias.py RUN RUN/checkpoints/iter1.pt --split train --labels RUN/pseudo/round1/labels
    python bench/model_bias.py RUN RUN/checkpoints/unsup_final.pt --split train,val --bn batch --shift
"""

from __future__ import annotations

import argparse
import itertools
import json
from pathlib import Path

import hydra
import numpy as np
import torch
from omegaconf import OmegaConf

from mvsself.data.dataset import pseudo_label_path
from mvsself.io import read_pfm
from mvsself.losses.pseudo import label_at
from mvsself.models import load_weights
from mvsself.models.batch import inference_mode
from mvsself.pseudo.stages import scene_shift
from mvsself.recon.shift import PhotometricShift

BINS = np.linspace(-0.5, 0.5, 6)  # where the truth lies in the range: five bins from near to far


def stats(errors: np.ndarray) -> dict[str, float]:
    errors = errors.astype(np.float64)
    absolute = np.abs(errors)
    return {
        "median": float(np.median(errors)) if errors.size else float("nan"),
        "mean": float(errors.mean()) if errors.size else float("nan"),
        "abs_median": float(np.median(absolute)) if errors.size else float("nan"),
        "within_2": float(100 * (absolute <= 2).mean()) if errors.size else float("nan"),
        "pixels": int(errors.size),
    }


def describe(s: dict[str, float]) -> str:
    return (
        f"median {s['median']:+7.3f}  mean {s['mean']:+7.3f}  |e| median {s['abs_median']:6.3f}  "
        f"within 2 {s['within_2']:5.1f} %  ({s['pixels']} px)"
    )


def windowed_expectation(prob: torch.Tensor, hypo: torch.Tensor, radius: int) -> torch.Tensor:
    """The expectation of ``hypo`` under ``prob`` ``(B, D, h, w)`` renormalised within ``radius`` planes of
    the argmax."""
    index = torch.arange(prob.shape[1], device=prob.device).view(1, -1, 1, 1)
    window = (index - prob.argmax(1, keepdim=True)).abs() <= radius
    weights = prob * window
    return (weights * hypo).sum(1) / weights.sum(1).clamp_min(1e-12)


class Tally:
    """Signed errors gathered per named measurement."""

    def __init__(self) -> None:
        self.errors: dict[str, list[np.ndarray]] = {}

    def add(self, name: str, estimate: torch.Tensor, truth: torch.Tensor, where: torch.Tensor) -> None:
        self.errors.setdefault(name, []).append((estimate - truth)[where].float().cpu().numpy())

    def summary(self) -> dict[str, dict[str, float]]:
        return {name: stats(np.concatenate(parts)) for name, parts in self.errors.items()}


def depth_range(sample, centre: bool) -> tuple[torch.Tensor, torch.Tensor]:
    """The sample's plane-sweep range, or (``--centre-range``) one as wide centred on its median true depth."""
    depth_min, depth_max = sample["depth_min"][None], sample["depth_max"][None]
    if centre:
        truth = sample["depth"]
        middle, half = truth[truth > 0].median(), (depth_max - depth_min) / 2
        depth_min, depth_max = middle - half, middle + half
    return depth_min, depth_max


def infer(net, sample, args, keep_volumes: bool = False):
    depth_min, depth_max = depth_range(sample, args.centre_range)
    return net(
        sample["images"][None],
        sample["intrinsics"][None],
        sample["extrinsics"][None],
        depth_min,
        depth_max,
        n_levels=args.levels,
        keep_volumes=keep_volumes,
    )


def scene_shifts(net, dataset, args) -> dict[int, float]:
    """Each scene's photometric shift of the model's depths (scene index -> shift, scene units), from every view
    of the scene under the first light it is sampled in; no ground truth is read."""
    search = PhotometricShift()
    depths: dict[int, dict[int, np.ndarray]] = {}
    light: dict[int, int] = {}
    for i, key in enumerate(dataset.keys):
        if light.setdefault(key.scene, key.light) != key.light:
            continue
        depths.setdefault(key.scene, {})[key.ref_view] = infer(net, dataset[i], args).depth[0].float().numpy()
    shifts = {}
    for index, views in depths.items():
        scene = dataset.scenes[index]
        estimate = scene_shift(search, scene, views, light[index])
        shifts[index] = estimate.shift
        edge = " (at the search's edge)" if estimate.at_edge else ""
        print(f"  {scene.name}: photometric shift {estimate.shift:+.3f}{edge}")
    return shifts


def measure(net, dataset, args, bn: str, labels: Path | None = None) -> dict[str, dict[str, float]]:
    tally = Tally()
    net.inference_batch_norm = bn
    with inference_mode(net, "off"):
        shifts = scene_shifts(net, dataset, args) if args.shift else {}
        for i in range(0, len(dataset), args.every):
            sample, key = dataset[i], dataset.keys[i]
            truth = sample["depth"][None]
            depth_min, depth_max = depth_range(sample, args.centre_range)
            out = infer(net, sample, args, keep_volumes=True)
            tally.add("final", out.depth, truth, truth > 0)
            if shifts:
                shifted = torch.where(out.depth > 0, out.depth + shifts[key.scene], out.depth)
                tally.add("final + the scene's photometric shift", shifted, truth, truth > 0)
            if labels is not None:
                label = torch.from_numpy(
                    read_pfm(pseudo_label_path(labels, dataset.scenes[key.scene].name, key.ref_view))
                )[None]
                tally.add("final vs labels", out.depth, label, (truth > 0) & (label > 0))
                tally.add("final where labelled", out.depth, truth, (truth > 0) & (label > 0))
                tally.add("final where unlabelled", out.depth, truth, (truth > 0) & (label == 0))
            if args.per_level:
                for level, level_depth in enumerate(out.depths):
                    target = label_at(truth, level_depth.shape[-2:])
                    tally.add(f"level {level}", level_depth, target, target > 0)
            if args.coarse:
                prob, hypo = out.prob_volumes[-1], out.hypotheses[-1]
                target = label_at(truth, prob.shape[-2:])
                where = target > 0
                tally.add("coarse soft-argmax", out.depths[-1], target, where)
                tally.add("coarse argmax plane", hypo.gather(1, prob.argmax(1, keepdim=True))[:, 0], target, where)
                for radius in (2, 4):
                    tally.add(f"coarse +-{radius} planes", windowed_expectation(prob, hypo, radius), target, where)
                position = (target - (depth_min + depth_max).view(-1, 1, 1) / 2) / (depth_max - depth_min).view(
                    -1, 1, 1
                )
                for lo, hi in itertools.pairwise(BINS):
                    in_bin = where & (position >= lo) & (position < hi)
                    name = f"coarse soft-argmax, truth at {lo:+.1f}..{hi:+.1f} of range"
                    tally.add(name, out.depths[-1], target, in_bin)
    return tally.summary()


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", type=Path, help="a run folder: its config.yaml gives the data and the model")
    parser.add_argument("ckpt", type=Path)
    parser.add_argument("--split", default="val", help="comma-separated: train, val, test")
    parser.add_argument("--lights", default="test", help="comma-separated light indices, 'test' or 'all'")
    parser.add_argument("--bn", default="running", help="comma-separated: running, batch")
    parser.add_argument("--labels", type=Path, default=None, help="a round's labels/ folder (train split)")
    parser.add_argument("--levels", type=int, default=None, help="pyramid levels (default: the model's)")
    parser.add_argument("--every", type=int, default=3, help="every n-th sample")
    parser.add_argument("--per-level", action="store_true", help="each pyramid level against the truth")
    parser.add_argument("--coarse", action="store_true", help="the coarsest level's regression, three ways")
    parser.add_argument("--centre-range", action="store_true", help="range centred on the median true depth")
    parser.add_argument("--shift", action="store_true", help="also with each scene's photometric shift")
    parser.add_argument("--json", type=Path, default=None, help="also write every figure here")
    args = parser.parse_args(argv)
    cfg = OmegaConf.load(args.run / "config.yaml")
    datamodule = hydra.utils.instantiate(cfg.data)
    datamodule.setup()
    net = hydra.utils.instantiate(cfg.model)
    load_weights(net, args.ckpt)
    if args.lights == "test":
        lights = [int(cfg.data.generator.test_light)]
    elif args.lights == "all":
        lights = list(range(int(cfg.data.generator.n_lights)))
    else:
        lights = [int(x) for x in args.lights.split(",")]
    results = {}
    for split in args.split.split(","):
        dataset = datamodule.dataset(split, n_src_views=2, image_set="train", depth_source="gt", lights=lights)
        for bn in args.bn.split(","):
            name = f"{split}, batch norm {bn}, lights {args.lights}" + (", range centred" if args.centre_range else "")
            results[name] = measure(net, dataset, args, bn, args.labels if split == "train" else None)
            print(f"{args.ckpt} on {name}")
            for what, s in results[name].items():
                print(f"  {what:<48} {describe(s)}")
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()

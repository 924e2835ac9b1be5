"""Train on ground truth degraded one way at a time: which property of the pseudo labels does the model learn?

Writes labels for every training view of a run's data -- the ground truth, degraded by ``--mode`` -- then
fits the pseudo-supervised module on them from ``--init`` for ``--steps`` steps (the self-training
round's L1 and learning rate) and saves ``OUT/net.pt``. Compare the result with its labels and the
truth with ``bench/model_bias.py``:

- ``holes``: the ground truth where a round's labels (``--labels``) exist, none elsewhere;
- ``shift``: the ground truth moved ``--shift`` scene units along the depth axis (negative: nearer);
- ``blur``: the ground truth box-filtered over ``--blur`` pixels where the whole window has depth.

    python bench/train_on_degraded.py RUN OUT --mode shift --shift -1.4 --init RUN/checkpoints/unsup_final.pt
    python bench/model_bias.py RUN OUT/net.pt --split train --labels OUT/labels
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import hydra
import lightning as L
import numpy as np
from omegaconf import OmegaConf

from mvsself.data.dataset import pseudo_label_path
from mvsself.io import read_pfm, write_pfm
from mvsself.losses.pseudo import PseudoDepthLoss
from mvsself.models import load_weights
from mvsself.models.checkpoint import write_weights
from mvsself.systems.pseudo_supervised import PseudoSupervisedMVSModule


def degrade(truth: np.ndarray, args: argparse.Namespace, label: np.ndarray | None) -> np.ndarray:
    if args.mode == "holes":
        return np.where(label > 0, truth, 0)
    if args.mode == "shift":
        return np.where(truth > 0, truth + args.shift, 0)
    window = (args.blur, args.blur)
    valid = (truth > 0).astype(np.float64)
    covered = cv2.blur(valid, window)
    mean = cv2.blur(np.where(truth > 0, truth, 0).astype(np.float64), window)
    return np.where(covered > 1 - 1e-6, mean / np.maximum(covered, 1e-12), 0)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", type=Path, help="a run folder: its config.yaml gives the data, model and lr")
    parser.add_argument("out", type=Path)
    parser.add_argument("--init", type=Path, required=True, help="the weights to start from")
    parser.add_argument("--mode", choices=("holes", "shift", "blur"), required=True)
    parser.add_argument("--labels", type=Path, default=None, help="a round's labels/ folder (--mode holes)")
    parser.add_argument("--shift", type=float, default=-1.4)
    parser.add_argument("--blur", type=int, default=3)
    parser.add_argument("--steps", type=int, default=120)
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args(argv)
    if args.mode == "holes" and args.labels is None:
        parser.error("--mode holes needs --labels")
    cfg = OmegaConf.load(args.run / "config.yaml")
    L.seed_everything(args.seed)
    datamodule = hydra.utils.instantiate(cfg.data)
    datamodule.setup()
    labels = args.out / "labels"
    for scene in datamodule.scenes("train"):
        for v in sorted(scene.pairs):
            label = read_pfm(pseudo_label_path(args.labels, scene.name, v)) if args.labels else None
            path = pseudo_label_path(labels, scene.name, v)
            path.parent.mkdir(parents=True, exist_ok=True)
            write_pfm(path, degrade(read_pfm(scene.views[v].depth), args, label).astype(np.float32))
    datamodule.use_pseudo_labels(labels)
    net = hydra.utils.instantiate(cfg.model)
    load_weights(net, args.init)
    optimizer = hydra.utils.instantiate(cfg.optim.optimizer, lr=cfg.pseudo.lr or cfg.optim.optimizer.lr)
    module = PseudoSupervisedMVSModule(net, PseudoDepthLoss(cfg.pseudo.loss), optimizer=optimizer)
    trainer = L.Trainer(
        accelerator="cpu",
        max_steps=args.steps,
        limit_val_batches=0,
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
    )
    trainer.fit(module, datamodule=datamodule)
    write_weights(args.out / "net.pt", net, "degraded")
    print(f"{args.mode}: {args.steps} steps -> {args.out / 'net.pt'}")


if __name__ == "__main__":
    main()

"""How strongly the self-training's two losses pull on the network: the gradient norm of the label loss and of
the unsupervised synthesis loss (on the pixels without a label, and on every pixel) over a few training
batches, and the ``pseudo.synthesis.weight`` that would give the synthesis term the label loss's pull, in scene
units and in depth intervals (``pseudo.synthesis.unit``: the batches' mean scene interval).

Adam divides each parameter's step by its gradient's running scale, so what the weight sets is the share of
the two losses in the direction of a step, not its length: equal norms is where neither dominates.

    python bench/loss_balance.py RUN --weights RUN/checkpoints/unsup_final.pt --labels RUN/pseudo/round1/labels

``--time`` also times a training step's forward and backward pass with the labels' loss alone and with the synthesis
term on the unlabelled pixels beside it, the two alternating on the same batches (what the term costs a round).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import hydra
import lightning as L
import torch
from omegaconf import OmegaConf

from mvsself.losses.pseudo import unlabelled_pixels
from mvsself.models import load_weights
from mvsself.models.batch import forward_batch


def gradient_norm(loss: torch.Tensor, params: list[torch.Tensor]) -> float:
    grads = torch.autograd.grad(loss, params, retain_graph=True, allow_unused=True)
    return float(torch.sqrt(sum((g.double() ** 2).sum() for g in grads if g is not None)))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", type=Path, help="a run folder: its config.yaml gives the data, model and losses")
    parser.add_argument("--weights", type=Path, required=True, help="the network's weights")
    parser.add_argument("--labels", type=Path, default=None, help="a round's labels/ folder (default: the truth)")
    parser.add_argument("--batches", type=int, default=8)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--time", action="store_true", help="time a step with and without the synthesis term")
    args = parser.parse_args(argv)
    cfg = OmegaConf.load(args.run / "config.yaml")
    L.seed_everything(args.seed, verbose=False)
    datamodule = hydra.utils.instantiate(cfg.data, _convert_="all")
    if args.labels is not None:
        datamodule.use_pseudo_labels(args.labels)
    else:
        datamodule.depth_source["train"] = "gt"
    datamodule.setup("fit")
    net = hydra.utils.instantiate(cfg.model)
    load_weights(net, args.weights)
    net.train()
    label_loss = hydra.utils.instantiate(cfg.system.pseudo_supervised.loss)
    synthesis_loss = hydra.utils.instantiate(cfg.loss)
    params = [p for p in net.parameters() if p.requires_grad]
    norms: dict[str, list[float]] = {"labels": [], "synthesis, unlabelled": [], "synthesis, all": []}
    unlabelled_share, intervals = [], []
    for i, batch in enumerate(datamodule.train_dataloader()):
        if i == args.batches:
            break
        out = forward_batch(net, batch)
        label = batch["depth"]
        intervals.append(float(batch["scene_interval"].mean()))
        norms["labels"].append(gradient_norm(label_loss(out.depths, label, batch.get("depth_spread"))["total"], params))
        pixels = unlabelled_pixels(label, out.depths)
        unlabelled_share.append(float(pixels[0].float().mean()))
        unlabelled = synthesis_loss(out, batch["extrinsics"], pixels)["total"]
        norms["synthesis, unlabelled"].append(gradient_norm(unlabelled, params))
        norms["synthesis, all"].append(gradient_norm(synthesis_loss(out, batch["extrinsics"])["total"], params))
    n = len(norms["labels"])
    mean = {k: sum(v) / n for k, v in norms.items()}
    interval = sum(intervals) / n
    print(f"{n} batches, pixels without a label at the finest level: {100 * sum(unlabelled_share) / n:.1f} %")
    print(f"scene interval (mean of the batches): {interval:.4g} scene units")
    for name, value in mean.items():
        weight = mean["labels"] / value
        balance = (
            ""
            if name == "labels"
            else f"   weight for the labels' pull: {weight:.3g} (unit scene), {weight / interval:.3g} (unit interval)"
        )
        print(f"gradient norm, {name:22s} {value:10.4g}{balance}")
    if args.time:
        time_steps(net, datamodule, label_loss, synthesis_loss, args.batches)


def time_steps(net, datamodule, label_loss, synthesis_loss, batches: int) -> None:
    """Mean seconds of a forward and backward pass, labels alone against labels + synthesis (unlabelled pixels),
    alternating on each batch so that a change of the machine's load falls on both."""
    seconds: dict[str, list[float]] = {"labels": [], "labels + synthesis": []}
    for i, batch in enumerate(datamodule.train_dataloader()):
        if i == batches:
            break
        for name in seconds:
            net.zero_grad(set_to_none=True)
            start = time.perf_counter()
            out = forward_batch(net, batch)
            loss = label_loss(out.depths, batch["depth"], batch.get("depth_spread"))["total"]
            if name != "labels":
                loss = (
                    loss
                    + synthesis_loss(out, batch["extrinsics"], unlabelled_pixels(batch["depth"], out.depths))["total"]
                )
            loss.backward()
            seconds[name].append(time.perf_counter() - start)
    mean = {k: sum(v[1:]) / max(1, len(v) - 1) for k, v in seconds.items()}  # the first batch warms up
    for name, value in mean.items():
        print(f"step (forward + backward), {name:18s} {value:7.3f} s")
    print(f"the synthesis term's cost: x{mean['labels + synthesis'] / mean['labels']:.2f} a step")


if __name__ == "__main__":
    main()

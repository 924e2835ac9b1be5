"""task=self_train: iterative self-training on pseudo labels (paper Algorithm 1, lines 2-7);
task=train_sup: the same training on ground-truth depth (the supervised upper bound);
task=pseudo: one pseudo-label round with the weights in ``ckpt``."""

from __future__ import annotations

import logging
from pathlib import Path

import hydra
from omegaconf import DictConfig

from mvsself.callbacks import PseudoLabelCallback
from mvsself.tasks.building import build_datamodule, build_net, build_system, build_trainer
from mvsself.tasks.held_out import evaluate_held_out
from mvsself.tasks.inputs import check_inputs
from mvsself.tasks.launching import join_launch, prepare_data, save_weights

log = logging.getLogger(__name__)


def self_train(cfg: DictConfig, run_dir: Path, metrics: dict, evaluate: bool = True) -> None:
    """task=self_train: from the weights in ``cfg.ckpt``, its inputs checked first (:func:`self_train_from`)."""
    if not cfg.ckpt:
        log.warning("task=self_train without ckpt: the first pseudo labels come from an untrained network")
    check_inputs(cfg, [cfg.ckpt], pseudo_labels=True)
    self_train_from(cfg, run_dir, metrics, cfg.ckpt or None, evaluate)


def self_train_from(
    cfg: DictConfig, run_dir: Path, metrics: dict, init: str | Path | None, evaluate: bool = True
) -> None:
    """Self-training from the weights in the file ``init`` (``None``: a random initialisation). ``evaluate``:
    the held-out error after training (the pipeline scores every stage itself)."""
    datamodule = prepare_data(cfg, metrics)
    lr = cfg.pseudo.get("lr")  # self-training's own learning rate, if set
    module = build_system(cfg, "pseudo_supervised", ckpt=init, **({"optimizer": {"lr": lr}} if lr is not None else {}))
    net = module.net
    callback: PseudoLabelCallback = hydra.utils.instantiate(cfg.pseudo.callback)
    trainer = build_trainer(
        cfg,
        stage="self",
        extra_callbacks=[callback],
        max_epochs=callback.max_epochs,
        max_steps=-1,
        limit_train_batches=cfg.pseudo.batches_per_epoch or 1.0,
        reload_dataloaders_every_n_epochs=1,
        val_check_interval=1.0,
        check_val_every_n_epoch=1,
    )
    resume = callback.checkpoint_dir / callback.resume_name if callback.checkpoint_dir else None
    if resume is not None and resume.is_file():
        log.info("self-training: resuming from %s", resume)
    trainer.fit(module, datamodule=datamodule, ckpt_path=resume if resume and resume.is_file() else None)
    metrics.update(callback.metrics)
    if evaluate:
        metrics.update(evaluate_held_out(cfg, net, datamodule, "held-out views, self-trained", trainer))


def train_sup(cfg: DictConfig, run_dir: Path, metrics: dict) -> None:
    datamodule = build_datamodule(cfg)
    if datamodule.depth_source["train"] != "gt":
        raise ValueError("task=train_sup trains on ground truth: set data.depth_source.train=gt")
    check_inputs(cfg, [cfg.ckpt])
    prepare_data(cfg, metrics, datamodule)
    module = build_system(cfg, "pseudo_supervised", ckpt=cfg.ckpt)
    net = module.net
    trainer = build_trainer(cfg, stage="sup")
    trainer.fit(module, datamodule=datamodule)
    save_weights(net, run_dir / "checkpoints" / "sup_final.pt", "sup")
    metrics.update(evaluate_held_out(cfg, net, datamodule, "held-out views, supervised", trainer))


def pseudo(cfg: DictConfig, run_dir: Path, metrics: dict) -> None:
    if not cfg.ckpt:
        raise ValueError("task=pseudo makes labels with a trained network: give ckpt=PATH")
    check_inputs(cfg, [cfg.ckpt], pseudo_labels=True)
    datamodule = prepare_data(cfg, metrics)
    net = build_net(cfg, ckpt=cfg.ckpt).to(join_launch(cfg))  # under torchrun: each process its share of the round
    callback: PseudoLabelCallback = hydra.utils.instantiate(cfg.pseudo.callback)
    result = callback.labeler.run(net, datamodule, callback.round_dir(1))
    metrics.update({f"pseudo/iter1/{k}": v for k, v in result.metrics.items()})
    metrics["pseudo/labels_dir"] = str(result.labels_dir)

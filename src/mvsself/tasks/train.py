"""task=train_unsup: unsupervised initialisation of the backbone on the configured data."""

from __future__ import annotations

from pathlib import Path

from omegaconf import DictConfig

from mvsself.tasks.building import build_system, build_trainer
from mvsself.tasks.held_out import evaluate_held_out
from mvsself.tasks.inputs import check_inputs
from mvsself.tasks.launching import prepare_data, save_weights


def train_unsup(cfg: DictConfig, run_dir: Path, metrics: dict, evaluate: bool = True) -> None:
    """task=train_unsup: from the weights in ``cfg.ckpt`` if given, its inputs checked first
    (:func:`train_unsup_from`)."""
    check_inputs(cfg, [cfg.ckpt])
    train_unsup_from(cfg, run_dir, metrics, cfg.ckpt or None, evaluate)


def train_unsup_from(
    cfg: DictConfig, run_dir: Path, metrics: dict, init: str | Path | None, evaluate: bool = True
) -> None:
    """Unsupervised training from the weights in the file ``init`` (``None``: a random initialisation).
    ``evaluate``: the held-out error before and after training. The pipeline turns it off: it scores every
    stage's model after training, and no report shows an untrained network's error."""
    datamodule = prepare_data(cfg, metrics)
    module = build_system(cfg, "unsupervised", ckpt=init)
    net = module.net
    if evaluate:
        before = evaluate_held_out(cfg, net, datamodule, "held-out views, untrained")
        metrics.update({f"before/{k}": v for k, v in before.items()})
    trainer = build_trainer(cfg, stage="unsup")
    trainer.fit(module, datamodule=datamodule)
    save_weights(net, run_dir / "checkpoints" / "unsup_final.pt", "unsup")
    if evaluate:  # after fit: under DDP each rank its share of the views
        metrics.update(evaluate_held_out(cfg, net, datamodule, "held-out views, trained", trainer))

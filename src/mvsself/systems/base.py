"""What every training mode shares: forward on a batch, optimiser, validation depth metrics.

A module's parts (``net``, ``loss``, ``optimizer``, ``scheduler``) are objects, or Hydra nodes with a
``_target_`` that the module builds (``conf/system``). Nodes are kept as the module's hyperparameters, so a
Lightning checkpoint of a module built from them loads alone: ``UnsupervisedMVSModule.load_from_checkpoint(path)``;
a part given as an object is passed again: ``load_from_checkpoint(path, net=my_net)``.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import hydra
import lightning as L
import torch
from omegaconf import DictConfig, OmegaConf
from torch import Tensor, nn

from mvsself.eval.depth_metrics import DepthMetrics
from mvsself.eval.pictures import maps_picture
from mvsself.models.batch import forward_batch


class MVSModule(L.LightningModule):
    """``net`` is the backbone; ``loss`` maps its output and the batch to terms (``default_loss`` when None);
    ``optimizer`` / ``scheduler`` are partial constructors (Hydra ``_partial_``)."""

    def __init__(
        self,
        net: nn.Module | Mapping,
        loss: nn.Module | Mapping | None = None,
        optimizer: Callable | Mapping | None = None,
        scheduler: Callable | Mapping | None = None,
        depth_thresholds: Sequence[float] = (2.0, 4.0, 8.0),
        on_nonfinite: str = "raise",
        own_parts: Mapping[str, Any] | None = None,
        own_settings: Mapping[str, Any] | None = None,
    ) -> None:
        """``own_parts`` / ``own_settings``: a subclass's further arguments, parts (objects or nodes, built here
        into attributes of their names) and plain values, kept as hyperparameters beside the shared ones."""
        super().__init__()
        if on_nonfinite not in ("raise", "skip"):
            raise ValueError(f"on_nonfinite must be 'raise' or 'skip', got {on_nonfinite!r}")
        if optimizer is None:
            raise ValueError(f"{type(self).__name__} needs an optimizer (a partial constructor or a Hydra node)")
        parts = {"net": net, "loss": loss, "optimizer": optimizer, "scheduler": scheduler, **(own_parts or {})}
        nodes = {name: _plain(part) for name, part in parts.items() if _is_node(part)}
        settings = {"depth_thresholds": list(depth_thresholds), "on_nonfinite": on_nonfinite, **(own_settings or {})}
        self.save_hyperparameters({**nodes, **settings}, logger=False)
        built = {name: hydra.utils.instantiate(node) if name in nodes else parts[name] for name, node in parts.items()}
        self.net = built["net"]
        self.loss = built["loss"] if built["loss"] is not None else self.default_loss()
        self.optimizer_factory, self.scheduler_factory = built["optimizer"], built["scheduler"]
        for name in own_parts or {}:
            setattr(self, name, built[name])
        self.on_nonfinite = on_nonfinite
        self.val_depth = DepthMetrics(depth_thresholds)

    def default_loss(self) -> nn.Module:
        raise ValueError(f"{type(self).__name__} needs a loss")

    def forward(self, batch: dict, n_levels: int | None = None):
        return forward_batch(self.net, batch, n_levels)

    def training_loss(self, terms: dict[str, Tensor], batch: dict) -> Tensor | None:
        """The loss to optimise (:meth:`checked_total`), with the terms logged.

        One host sync a step, in :meth:`checked_total` (skipping a batch, or naming it, must be decided
        before the optimiser steps); the loss it hands back is ``terms["total"]`` exactly when that is finite.
        """
        total = self.checked_total(terms, batch)
        batch_size = batch["images"].shape[0]
        if total is terms["total"]:
            self.log_terms("train", terms, batch_size)
        elif total is not None:  # skipped under DDP: logged with no weight, so every rank syncs the same keys
            self.log_terms("train", {k: torch.zeros_like(v) for k, v in terms.items()}, 0, on_step=False)
        return total

    def log_terms(self, prefix: str, terms: dict[str, Tensor], batch_size: int, on_step: bool = True) -> None:
        """``<prefix>/<term>_step`` (this process's batch) and ``<prefix>/<term>_epoch`` (the mean over every
        process's batches: only the epoch's values are synchronised, at its end, when all ranks meet anyway)."""
        values = {f"{prefix}/{k}": v.detach() for k, v in terms.items()}
        if on_step:
            self.log_dict(
                {f"{k}_step": v for k, v in values.items()}, batch_size=batch_size, on_step=True, on_epoch=False
            )
        self.log_dict(
            {f"{k}_epoch": v for k, v in values.items()},
            batch_size=batch_size,
            on_step=False,
            on_epoch=True,
            sync_dist=True,
        )

    def checked_total(self, terms: dict[str, Tensor], batch: dict) -> Tensor | None:
        """The loss to optimise; a non-finite one stops training with the batch named, or skips it: ``None`` in
        one process; under DDP, where every rank must back-propagate in step, a zero loss on every parameter
        (this rank adds zero gradients to the average, and the optimiser still steps)."""
        total = terms["total"]
        if bool(torch.isfinite(total)):  # the step's one host sync
            return total
        where = f"step {self.global_step}, scene {batch['scene']}, views {batch['view_ids'].tolist()}"
        if self.on_nonfinite == "raise":
            raise FloatingPointError(
                f"non-finite loss ({float(total)}) at {where}; on_nonfinite_loss=skip skips such batches"
            )
        self.log("train/skipped_batches", 1.0, reduce_fx="sum", on_step=False, on_epoch=True)
        if self._trainer is not None and self._trainer.world_size > 1:
            return sum((p * 0).sum() for p in self.net.parameters() if p.requires_grad)
        return None

    def validation_step(self, batch: dict, batch_idx: int) -> None:
        painting = batch_idx == 0 and self._image_writers() and not self.trainer.sanity_checking
        if "depth" not in batch and not painting:  # no ground truth in this data: nothing to measure
            return
        out = self(batch)
        if "depth" in batch:
            self.val_depth.update(out.depth, batch["depth"], batch["depth_mask"])
        if painting:
            self._log_maps(batch, out)

    def _image_writers(self) -> list:
        """The loggers that take images (TensorBoard's ``SummaryWriter``); none before a trainer has the module."""
        if self._trainer is None:
            return []
        return [lg.experiment for lg in self.loggers if callable(getattr(lg.experiment, "add_image", None))]

    def _log_maps(self, batch: dict, out) -> None:
        """The first validation view's depth, confidence and error maps, under ``val/maps/<scene>``."""
        gt = batch["depth"][0].float().cpu().numpy() if "depth" in batch else None
        picture = maps_picture(
            out.depth[0].detach().float().cpu().numpy(),
            out.confidence[0].detach().float().cpu().numpy(),
            gt,
            max_error=max(self.val_depth.thresholds, default=8.0),
        )
        for writer in self._image_writers():
            writer.add_image(f"val/maps/{batch['scene'][0]}", picture, self.global_step, dataformats="HWC")

    def on_validation_epoch_end(self) -> None:
        if self.val_depth.update_count:
            self.log_dict({f"val/depth/{k}": v for k, v in self.val_depth.compute().items()}, prog_bar=True)
        self.val_depth.reset()

    def configure_optimizers(self):
        optimizer = self.optimizer_factory(params=self.net.parameters())
        if self.scheduler_factory is None:
            return optimizer
        scheduler = {"scheduler": self.scheduler_factory(optimizer), "interval": "epoch"}
        return {"optimizer": optimizer, "lr_scheduler": scheduler}


def _is_node(part: Any) -> bool:
    return isinstance(part, Mapping | DictConfig) and "_target_" in part


def _plain(node: Mapping | DictConfig) -> dict:
    """A Hydra node as plain containers: what a checkpoint's safe unpickler reads back."""
    if not isinstance(node, DictConfig):
        node = OmegaConf.create(dict(node))
    return OmegaConf.to_container(node, resolve=True)  # a node inside a whole config resolves against it

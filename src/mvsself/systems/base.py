"""What every training mode shares: forward on a batch, optimiser, validation depth metrics."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import lightning as L
import torch
from torch import Tensor, nn

from mvsself.eval.depth_metrics import DepthMetrics
from mvsself.models.batch import forward_batch


class MVSModule(L.LightningModule):
    """``net`` is the backbone; ``optimizer`` / ``scheduler`` are partial constructors (Hydra ``_partial_``)."""

    def __init__(
        self,
        net: nn.Module,
        optimizer: Callable,
        scheduler: Callable | None = None,
        depth_thresholds: Sequence[float] = (2.0, 4.0, 8.0),
        on_nonfinite: str = "raise",
    ) -> None:
        super().__init__()
        if on_nonfinite not in ("raise", "skip"):
            raise ValueError(f"on_nonfinite must be 'raise' or 'skip', got {on_nonfinite!r}")
        self.on_nonfinite = on_nonfinite
        self.net = net
        self.optimizer_factory, self.scheduler_factory = optimizer, scheduler
        self.val_depth = DepthMetrics(depth_thresholds)

    def forward(self, batch: dict, n_levels: int | None = None):
        return forward_batch(self.net, batch, n_levels)

    def log_terms(self, prefix: str, terms: dict[str, Tensor], batch_size: int) -> None:
        self.log_dict(
            {f"{prefix}/{k}": v.detach() for k, v in terms.items()},
            batch_size=batch_size,
            prog_bar=False,
            on_step=True,
            on_epoch=True,
        )

    def checked_total(self, terms: dict[str, Tensor], batch: dict) -> Tensor | None:
        """The loss to optimise; a non-finite one stops training with the batch named, or skips it: ``None`` in
        one process; under DDP, where every rank must back-propagate in step, a zero loss on every parameter
        (this rank adds zero gradients to the average, and the optimiser still steps)."""
        total = terms["total"]
        if torch.isfinite(total):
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
        if "depth" not in batch:  # no ground truth in this data: nothing to measure
            return
        out = self(batch)
        self.val_depth.update(out.depth, batch["depth"], batch["depth_mask"])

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

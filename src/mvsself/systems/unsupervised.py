"""Unsupervised initialisation (paper sec. 3.2): train the backbone with the image-synthesis loss."""

from __future__ import annotations

from mvsself.losses.unsupervised import SynthesisLoss
from mvsself.systems.base import MVSModule


class UnsupervisedMVSModule(MVSModule):
    """Ground truth, when a batch has it, is only ever used for validation metrics."""

    def __init__(self, net, loss: SynthesisLoss, **kwargs) -> None:
        super().__init__(net, **kwargs)
        self.loss = loss

    def training_step(self, batch: dict, batch_idx: int):
        out = self(batch)
        terms = self.loss(out, batch["extrinsics"])
        total = self.checked_total(terms, batch)
        if total is not None:
            self.log_terms("train", terms, batch_size=batch["images"].shape[0])
        return total

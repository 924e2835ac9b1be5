"""Unsupervised initialisation (paper sec. 3.2): train the backbone with the image-synthesis loss."""

from __future__ import annotations

from mvsself.systems.base import MVSModule


class UnsupervisedMVSModule(MVSModule):
    """``loss``: a :class:`~mvsself.losses.SynthesisLoss`. Ground truth, when a batch has it, is only ever
    used for validation metrics."""

    def training_step(self, batch: dict, batch_idx: int):
        out = self(batch)
        terms = self.loss(out, batch["extrinsics"])
        return self.training_loss(terms, batch)

"""Self-training on pseudo labels (paper sec. 3.3), or supervised training on ground truth.

Which labels a batch carries is the data's choice (``data.depth_source.train``: ``pseudo`` or
``gt``); the module only regresses every level's depth onto ``batch["depth"]``.
"""

from __future__ import annotations

from mvsself.losses.pseudo import PseudoDepthLoss
from mvsself.systems.base import MVSModule


class PseudoSupervisedMVSModule(MVSModule):
    def __init__(self, net, loss: PseudoDepthLoss | None = None, **kwargs) -> None:
        super().__init__(net, **kwargs)
        self.loss = loss or PseudoDepthLoss()

    def training_step(self, batch: dict, batch_idx: int):
        if "depth" not in batch:
            raise ValueError("pseudo-supervised training needs labels: set data.depth_source.train to pseudo or gt")
        out = self(batch)
        terms = self.loss(out.depths, batch["depth"])
        total = self.checked_total(terms, batch)
        if total is not None:
            self.log_terms("train", terms, batch_size=batch["images"].shape[0])
        return total

"""Self-training on pseudo labels (paper sec. 3.3), or supervised training on ground truth.

Which labels a batch carries is the data's choice (``data.depth_source.train``: ``pseudo`` or
``gt``); the module only regresses every level's depth onto ``batch["depth"]``.
"""

from __future__ import annotations

from mvsself.losses.pseudo import PseudoDepthLoss
from mvsself.systems.base import MVSModule


class PseudoSupervisedMVSModule(MVSModule):
    """``loss``: a :class:`~mvsself.losses.pseudo.PseudoDepthLoss` (default: L1)."""

    def default_loss(self) -> PseudoDepthLoss:
        return PseudoDepthLoss()

    def training_step(self, batch: dict, batch_idx: int):
        if "depth" not in batch:
            raise ValueError("pseudo-supervised training needs labels: set data.depth_source.train to pseudo or gt")
        out = self(batch)
        terms = self.loss(out.depths, batch["depth"], batch.get("depth_spread"))
        return self.training_loss(terms, batch)

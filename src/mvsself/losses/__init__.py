"""Training losses: the unsupervised image-synthesis loss and the pseudo-label L1."""

from mvsself.losses.unsupervised import TERMS, SynthesisLoss

__all__ = ["TERMS", "SynthesisLoss"]

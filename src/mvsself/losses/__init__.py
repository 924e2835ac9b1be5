"""Training losses: the unsupervised image-synthesis loss and the pseudo-label L1."""

from mvsself.losses.pseudo import PseudoDepthLoss
from mvsself.losses.unsupervised import TERMS, SynthesisLoss

__all__ = ["TERMS", "PseudoDepthLoss", "SynthesisLoss"]
